"""package_addon.py --build-for (docs/building.md): building the module for another platform's
Python with a CMake toolchain file, then packing it under the target's platform tag.

The first tests run no compiler (a stand-in for cmake writes the build's outputs): the cmake
command line, the module suffix and platform tag of each target, and the refusals. The last one
cross-builds the real module for Linux aarch64 (Debian's g++-aarch64-linux-gnu and
libpythonX.Y-dev:arm64) and checks its ELF machine and the zips. It skips, saying what is missing,
without them or with MOTIONCLR_SKIP_CROSS_BUILD=1. Its cost: the whole library compiled for
aarch64, a few minutes per core on a cold build folder (build/cross/...); seconds once built.
"""

import importlib.util
import os
import pathlib
import shutil
import subprocess
import sys
import zipfile

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = REPO / "native" / "tools" / "package_addon.py"
TOOLCHAIN = REPO / "native" / "tools" / "toolchain-aarch64-linux-gnu.cmake"
PY = (sys.version_info[0], sys.version_info[1])
PY_TEXT = f"{PY[0]}.{PY[1]}"
SUFFIX = f".cpython-{PY[0]}{PY[1]}-aarch64-linux-gnu.so"
ARM64_PYCONFIG = pathlib.Path(f"/usr/include/aarch64-linux-gnu/python{PY_TEXT}/pyconfig.h")
MODELS_READY = all(
    (REPO / "models" / n).is_file() for n in ("motionclr-default.safetensors", "minilm-l6-v2.safetensors")
)


@pytest.fixture(scope="module")
def pa():
    spec = importlib.util.spec_from_file_location("package_addon", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def elf(machine, marker=b"MOTIONCLR_BUILD_TARGET=portable"):
    """A little-endian 64-bit ELF header for e_machine `machine`, then the build-target marker."""
    head = bytearray(64)
    head[:4] = b"\x7fELF"
    head[4], head[5] = 2, 1
    head[18:20] = machine.to_bytes(2, "little")
    return bytes(head) + b"\0" * 64 + marker + b"\0"


def fake_headers(folder, py=PY):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "Python.h").write_text("")
    (folder / "patchlevel.h").write_text(f"#define PY_MAJOR_VERSION {py[0]}\n#define PY_MINOR_VERSION {py[1]}\n")
    return folder


class FakeCmake:
    """Stands in for subprocess.run: records each command; the build step writes the package
    folder the real build would (the Python files and a module with the given bytes)."""

    def __init__(self, module_bytes, cache_flags=""):
        self.module_bytes, self.cache_flags, self.commands = module_bytes, cache_flags, []

    def __call__(self, cmd, **_):
        self.commands.append(cmd)
        build_dir = pathlib.Path(cmd[cmd.index("-B") + 1] if "-B" in cmd else cmd[2])
        if "-B" in cmd:
            build_dir.mkdir(parents=True, exist_ok=True)
            (build_dir / "CMakeCache.txt").write_text(f"CMAKE_CXX_FLAGS:STRING={self.cache_flags}\n")
        else:
            pkg = build_dir / "python" / "motionclr"
            pkg.mkdir(parents=True, exist_ok=True)
            for src in (REPO / "native" / "python" / "motionclr").glob("*.py"):
                shutil.copy(src, pkg / src.name)
            (pkg / f"_motionclr{SUFFIX}").write_bytes(self.module_bytes)
        return subprocess.CompletedProcess(cmd, 0)


# ---- no compiler ------------------------------------------------------------------------------


def test_the_toolchain_names_its_target(pa):
    assert pa.toolchain_system(str(TOOLCHAIN)) == ("Linux", "aarch64")


def test_module_suffix_of_each_target(pa):
    assert pa.default_ext_suffix((3, 11), "Linux", "aarch64") == ".cpython-311-aarch64-linux-gnu.so"
    assert pa.default_ext_suffix((3, 13), "Linux", "x86_64") == ".cpython-313-x86_64-linux-gnu.so"
    assert pa.default_ext_suffix((3, 11), "Darwin", "arm64") == ".cpython-311-darwin.so"
    assert pa.default_ext_suffix((3, 11), "Windows", "AMD64") == ".cp311-win_amd64.pyd"
    assert pa.default_ext_suffix((3, 11), "Windows", "ARM64") == ".cp311-win_arm64.pyd"
    assert pa.default_ext_suffix((3, 11), "Linux", "riscv64") is None  # then --python-ext-suffix


def test_platform_tag_comes_from_the_binary(pa, tmp_path):
    def tag(data):
        p = tmp_path / "m"
        p.write_bytes(data)
        return pa.binary_platform(str(p))

    assert tag(elf(183)) == "linux-arm64"
    assert tag(elf(62)) == "linux-x64"
    assert tag(b"\xcf\xfa\xed\xfe" + (0x0100000C).to_bytes(4, "little") + b"\0" * 64) == "macos-arm64"
    assert tag(b"\xcf\xfa\xed\xfe" + (0x01000007).to_bytes(4, "little") + b"\0" * 64) == "macos-x64"
    pe = bytearray(256)
    pe[:2], pe[60:64], pe[128:132], pe[132:134] = b"MZ", (128).to_bytes(4, "little"), b"PE\0\0", b"\x64\x86"
    assert tag(bytes(pe)) == "windows-x64"
    with pytest.raises(pa.PackageError, match="not a compiled module"):
        tag(b"#!/bin/sh\n")


def test_configure_command_passes_the_target_python_and_no_native_tuning(pa):
    cmd = pa.cross_configure_command("/t/tc.cmake", "/b", "/inc/python3.11", ".cpython-311-aarch64-linux-gnu.so")
    assert cmd[:5] == ["cmake", "-S", str(REPO), "-B", "/b"]
    for arg in (
        "-DCMAKE_TOOLCHAIN_FILE=/t/tc.cmake",
        "-DPython3_INCLUDE_DIR=/inc/python3.11",
        "-DPYTHON_MODULE_EXTENSION=.cpython-311-aarch64-linux-gnu.so",
        "-DMOTIONCLR_NATIVE_ARCH=OFF",
        "-DMOTIONCLR_BUILD_TESTS=OFF",
    ):
        assert arg in cmd
    assert not any("Python3_EXECUTABLE" in a for a in cmd)  # the target's interpreter is never run


@pytest.mark.skipif(not MODELS_READY, reason="models/minilm-l6-v2.safetensors is missing (native/tools/build.sh)")
def test_cross_build_is_packed_under_the_targets_tag(pa, tmp_path, monkeypatch, capsys):
    fake = FakeCmake(elf(183))
    monkeypatch.setattr(pa.subprocess, "run", fake)
    inc = fake_headers(tmp_path / "include")
    out = tmp_path / "dist"
    rc = pa.main(["--build-for", str(TOOLCHAIN), "--target-python", PY_TEXT, "--python-include", str(inc),
                  "--build-dir", str(tmp_path / "b"), "--out", str(out), "--jobs", "1"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    configure, build = fake.commands
    assert f"-DPython3_INCLUDE_DIR={inc}" in configure and f"-DPYTHON_MODULE_EXTENSION={SUFFIX}" in configure
    assert build[-4:] == ["--target", "_motionclr", "-j", "1"]
    names = sorted(p.name for p in out.iterdir())
    tag = f"cp{PY[0]}{PY[1]}-linux-arm64.zip"
    assert len(names) == 2 and all(n.endswith(tag) for n in names), names  # not this machine's x64
    with zipfile.ZipFile(next(p for p in out.iterdir() if "-extension-" in p.name)) as z:
        assert f"motionclr/_motionclr{SUFFIX}" in z.namelist() and "blender_manifest.toml" in z.namelist()


def test_cross_build_refusals(pa, tmp_path, monkeypatch):
    inc = fake_headers(tmp_path / "include")
    builds = iter(range(100))

    def cross(module_bytes, cache_flags="", headers=inc):
        monkeypatch.setattr(pa.subprocess, "run", FakeCmake(module_bytes, cache_flags))
        native = pa.cross_build(str(TOOLCHAIN), PY, str(headers), None, str(tmp_path / f"b{next(builds)}"))
        pa.check_portable(pa.native_abis(native)[PY])

    with pytest.raises(pa.PackageError, match="was built with -march=native"):
        cross(elf(183, b"MOTIONCLR_BUILD_TARGET=native"))
    with pytest.raises(pa.PackageError, match="tunes for the build machine"):
        cross(elf(183), cache_flags="-O2 -march=native")
    with pytest.raises(pa.PackageError, match="is a linux-x64 binary, but .* targets aarch64"):
        cross(elf(62))  # the host's compiler slipped in
    with pytest.raises(pa.PackageError, match="headers of Python 2.7"):
        cross(elf(183), headers=fake_headers(tmp_path / "old", (2, 7)))


def test_cross_options_need_each_other():
    def run(*args):
        return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=60)

    r = run("--build-for", str(TOOLCHAIN))
    assert r.returncode == 2 and "needs --target-python" in r.stderr
    r = run("--build-for", str(TOOLCHAIN), "--target-python", "3.11", "--legacy-python", "3.10")
    assert r.returncode == 2 and "one module" in r.stderr
    r = run("--target-python", "3.11", "--legacy-python", "3.11", "--extension-python", "3.11")
    assert r.returncode == 2 and "goes with --build-for" in r.stderr


# ---- the real cross build ---------------------------------------------------------------------


def _cross_missing():
    if os.environ.get("MOTIONCLR_SKIP_CROSS_BUILD") == "1":
        return "MOTIONCLR_SKIP_CROSS_BUILD=1"
    if not shutil.which("aarch64-linux-gnu-g++"):
        return "no aarch64-linux-gnu-g++ (apt-get install g++-aarch64-linux-gnu)"
    if not ARM64_PYCONFIG.is_file():
        return (
            f"no arm64 Python {PY_TEXT} headers ({ARM64_PYCONFIG}): dpkg --add-architecture arm64 && "
            f"apt-get update && apt-get install libpython{PY_TEXT}-dev:arm64"
        )
    if not shutil.which("cmake"):
        return "no cmake"
    if not MODELS_READY:
        return "models/minilm-l6-v2.safetensors is missing (native/tools/build.sh)"
    return None


@pytest.mark.skipif(_cross_missing() is not None, reason=f"aarch64 cross build: {_cross_missing()}")
def test_aarch64_cross_build(tmp_path):
    """Minutes on a cold build/cross folder (the library for aarch64), seconds when built."""
    out = tmp_path / "dist"
    r = subprocess.run(
        [sys.executable, str(SCRIPT), "--build-for", str(TOOLCHAIN), "--target-python", PY_TEXT, "--out", str(out)],
        capture_output=True, text=True, timeout=3600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    names = sorted(p.name for p in out.iterdir())
    assert len(names) == 2 and all(n.endswith(f"-cp{PY[0]}{PY[1]}-linux-arm64.zip") for n in names), names
    assert sum("-legacy-" in n for n in names) == sum("-extension-" in n for n in names) == 1, names
    root = tmp_path / "unzipped"
    with zipfile.ZipFile(next(p for p in out.iterdir() if "-extension-" in p.name)) as z:
        assert f"motionclr/_motionclr{SUFFIX}" in z.namelist()
        z.extractall(root)
    so = root / "motionclr" / f"_motionclr{SUFFIX}"
    head = so.read_bytes()[:20]
    assert head[:4] == b"\x7fELF" and int.from_bytes(head[18:20], "little") == 183  # EM_AARCH64
    if shutil.which("file"):
        assert "ARM aarch64" in subprocess.run(["file", str(so)], capture_output=True, text=True).stdout
    assert b"MOTIONCLR_BUILD_TARGET=portable" in so.read_bytes()
