"""Builds the two installable add-on archives into build/dist (or --out):

  motionclr_addon-<version>-legacy-cp<XY>-<platform>.zip     Blender 3.x-4.1 (and legacy installs
      on 4.2+): top folder `motionclr_addon` (the module name), bl_info in its __init__.py.
  motionclr-<version>-extension-cp<XY>-<platform>.zip        Blender 4.2+: blender_manifest.toml at
      the root (Extensions > Install from Disk).

Each holds the add-on's Python files, the native engine package (`motionclr/`: every module of
native/python/motionclr/*.py and the compiled module for the Python of the Blender it targets),
rigs/*.json and the default model with its MiniLM text encoder. The target Pythons are detected
(the legacy one from `--blender`, default the `blender` on PATH; the extension's from the Blender
series its manifest allows), and the build fails, not the user's install, when the native module
for one of them is missing.

    python3 native/tools/package_addon.py [--native-dir build/python/motionclr] [--out build/dist]

(--native-dir defaults to $MOTIONCLR_PYTHON_DIR/motionclr when that is set, like addon/native.py)

The script packs a module that is already built; it refuses one built with -march=native
(MOTIONCLR_NATIVE_ARCH=ON), since the zip must run on any x86-64 CPU: the portable build picks its
kernels at load (docs/cpu-dispatch.md).

Given a CMake toolchain file, it first builds the module for that target, then packs it
(docs/building.md):

    python3 native/tools/package_addon.py --build-for native/tools/toolchain-aarch64-linux-gnu.cmake \
        --target-python 3.11 [--python-include /usr/include/python3.11] \
        [--python-ext-suffix .cpython-311-aarch64-linux-gnu.so] [--build-dir build/cross/...]

The target's Python is never run: its headers (--python-include; default /usr/include/pythonX.Y,
where Debian's libpythonX.Y-dev:<arch> puts them) and its extension-module suffix
(--python-ext-suffix; default: CPython's for the toolchain's CMAKE_SYSTEM_NAME and
CMAKE_SYSTEM_PROCESSOR) go to CMake as Python3_INCLUDE_DIR and PYTHON_MODULE_EXTENSION. Only the
_motionclr target is built, portable (MOTIONCLR_NATIVE_ARCH=OFF, tests off), in a build folder of
its own, and both zips carry that one module: their platform tag is read from the module's own
binary header (ELF, Mach-O or PE), not from this machine.
"""

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import zipfile

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODULE_NAME = "motionclr_addon"
# Python minor of official Blender builds, by series (blender.org release notes); 4.2 is the
# first series with extensions. Used for the extension archive's target.
BLENDER_PYTHON = {(4, 2): (3, 11), (4, 3): (3, 11), (4, 4): (3, 11), (4, 5): (3, 11), (5, 0): (3, 11),
                  (5, 1): (3, 13), (5, 2): (3, 13)}  # fmt: skip
MODELS = ("motionclr-default.safetensors", "minilm-l6-v2.safetensors", "README.md")


class PackageError(Exception):
    pass


def _platform():
    machine = os.uname().machine if hasattr(os, "uname") else "x86_64"
    arch = {"x86_64": "x64", "AMD64": "x64", "aarch64": "arm64", "arm64": "arm64"}.get(machine, machine)
    osname = {"linux": "linux", "darwin": "macos", "win32": "windows"}[sys.platform]
    return f"{osname}-{arch}"


# Binary header -> (os, arch) of the platform tag. ELF e_machine, Mach-O cputype, PE machine.
_ELF_ARCH = {62: "x64", 183: "arm64", 3: "x86", 40: "arm"}
_MACHO_ARCH = {0x01000007: "x64", 0x0100000C: "arm64"}
_PE_ARCH = {0x8664: "x64", 0xAA64: "arm64", 0x14C: "x86"}
# CMAKE_SYSTEM_PROCESSOR of a toolchain file -> the arch of the platform tag.
_PROCESSOR_ARCH = {"x86_64": "x64", "amd64": "x64", "x64": "x64", "aarch64": "arm64", "arm64": "arm64"}


def binary_platform(path):
    """The platform tag ("linux-arm64", "macos-x64", "windows-x64", ...) a compiled module was
    built for, read from its own header, so that a cross build is named for its target."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if head[:4] == b"\x7fELF":
        order = "little" if head[5] == 1 else "big"
        machine = int.from_bytes(head[18:20], order)
        osname, arch = "linux", _ELF_ARCH.get(machine)
    elif head[:4] in (b"\xcf\xfa\xed\xfe", b"\xce\xfa\xed\xfe"):  # Mach-O, little-endian
        osname, arch = "macos", _MACHO_ARCH.get(int.from_bytes(head[4:8], "little"))
    elif head[:4] == b"\xca\xfe\xba\xbe":  # a fat (universal) Mach-O
        osname, arch = "macos", "universal2"
    elif head[:2] == b"MZ" and len(head) >= 64:
        pe = int.from_bytes(head[60:64], "little")
        ok = head[pe : pe + 4] == b"PE\0\0"
        osname, arch = "windows", _PE_ARCH.get(int.from_bytes(head[pe + 4 : pe + 6], "little")) if ok else None
    else:
        raise PackageError(f"{path} is not a compiled module (no ELF, Mach-O or PE header)")
    if arch is None:
        raise PackageError(f"{path}: a {osname} binary for a processor this script has no tag for")
    return f"{osname}-{arch}"


def native_abis(native_dir):
    """Python (major, minor) of every compiled _motionclr module in the native package folder."""
    abis = {}
    for path in glob.glob(os.path.join(native_dir, "_motionclr.*")):
        m = re.search(r"\.cpython-(\d)(\d+)", os.path.basename(path)) or re.search(r"\.cp(\d)(\d+)", path)
        if m:
            abis[(int(m.group(1)), int(m.group(2)))] = path
    return abis


def build_target(native_so):
    """What the module's build was compiled for: "portable" or "native" (the library writes
    MOTIONCLR_BUILD_TARGET=<that> into the binary, ops/dispatch.h); None for a build older than
    the runtime CPU dispatch."""
    with open(native_so, "rb") as f:
        data = f.read()
    for target in ("portable", "native"):
        if b"MOTIONCLR_BUILD_TARGET=" + target.encode() in data:
            return target
    return None


def check_portable(native_so):
    """The add-on runs on artists' machines: never ship a -march=native build (it stops with an
    illegal instruction on a CPU older than the build machine's)."""
    target = build_target(native_so)
    if target == "portable":
        return
    what = (
        "was built with -march=native (MOTIONCLR_NATIVE_ARCH=ON)"
        if target == "native"
        else "predates the runtime CPU dispatch (no build-target marker)"
    )
    raise PackageError(
        f"{native_so} {what}: rebuild portable (bash native/tools/build.sh, MOTIONCLR_NATIVE_ARCH unset or OFF)"
    )


def blender_python(blender, native_dir):
    """(major, minor) of the Python inside a Blender executable, Blender's own version, and whether
    that Blender can import the compiled module of native_dir ("ok" or the error).

    Only the compiled core is imported: it is what fits one Python and not another. The package's
    Python modules import numpy, which a Blender started from here need not find (a pyenv Python
    running this script puts its own prefix first on PATH, and Debian's Blender then takes that
    prefix); the install tests load the whole package in a Blender started as an artist would."""
    expr = (
        "import sys, bpy, importlib.util as u, importlib.machinery as mach\n"
        "print('MCLR', *sys.version_info[:2], *bpy.app.version[:2])\n"
        f"d = {native_dir!r}\n"
        "try:\n"
        "    s = mach.FileFinder(d, (mach.ExtensionFileLoader, mach.EXTENSION_SUFFIXES)).find_spec('_motionclr')\n"
        "    if s is None:\n"
        "        raise ImportError('no _motionclr module for this Python')\n"
        "    m = u.module_from_spec(s); s.loader.exec_module(m); m.Engine\n"
        "    print('MCLR_IMPORT ok')\n"
        "except Exception as e:\n"
        "    print('MCLR_IMPORT', type(e).__name__, e)\n"
    )
    try:
        r = subprocess.run([blender, "-b", "--factory-startup", "--python-expr", expr], capture_output=True,
                           text=True, timeout=300)  # fmt: skip
    except FileNotFoundError as exc:
        raise PackageError(f"Blender not found: {blender} (pass --blender or --legacy-python)") from exc
    m = re.search(r"^MCLR (\d+) (\d+) (\d+) (\d+)$", r.stdout, re.M)
    imp = re.search(r"^MCLR_IMPORT (.*)$", r.stdout, re.M)
    if not m or not imp:
        raise PackageError(f"could not read the Python version of {blender}: {r.stdout[-500:]}{r.stderr[-500:]}")
    return (int(m.group(1)), int(m.group(2))), (int(m.group(3)), int(m.group(4))), imp.group(1)


def manifest_fields():
    with open(os.path.join(REPO, "blender_manifest.toml")) as f:
        text = f.read()
    fields = dict(re.findall(r'^(\w+)\s*=\s*"([^"]*)"', text, re.M))
    return text, fields


def addon_version():
    with open(os.path.join(REPO, "addon", "__init__.py")) as f:
        m = re.search(r'"version":\s*\((\d+),\s*(\d+),\s*(\d+)\)', f.read())
    return ".".join(m.groups())


def package_modules():
    """The Python files of the `motionclr` package (native/python/motionclr/*.py: __init__.py and
    its pure-Python modules), which the build copies beside the compiled module."""
    names = sorted(os.path.basename(p) for p in glob.glob(os.path.join(REPO, "native", "python", "motionclr", "*.py")))
    if "__init__.py" not in names:
        raise PackageError("native/python/motionclr/__init__.py is missing")
    return names


def _files(native_so, native_dir):
    """(archive-relative path, source path) of everything the add-on ships."""
    out = []
    for path in sorted(glob.glob(os.path.join(REPO, "addon", "*.py"))):
        out.append((os.path.basename(path), path))
    for name in package_modules():
        path = os.path.join(native_dir, name)
        if not os.path.isfile(path):
            raise PackageError(
                f"{native_dir} lacks motionclr/{name} of native/python/motionclr: rebuild (native/tools/build.sh)"
            )
        out.append((f"motionclr/{name}", path))
    out.append((f"motionclr/{os.path.basename(native_so)}", native_so))
    rigs = sorted(glob.glob(os.path.join(REPO, "rigs", "*.json")))
    if not rigs:
        raise PackageError("rigs/*.json is empty: the bone-map presets are missing")
    out += [(f"rigs/{os.path.basename(p)}", p) for p in rigs]
    for name in MODELS:
        path = os.path.join(REPO, "models", name)
        if not os.path.isfile(path):
            raise PackageError(f"models/{name} is missing (the MiniLM encoder is made by the build set-up)")
        out.append((f"models/{name}", path))
    return out


def _write_zip(path, prefix, files, extra=()):
    tmp = path + ".tmp"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        for rel, src in files:
            z.write(src, prefix + rel, compress_type=zipfile.ZIP_STORED if rel.endswith(".safetensors") else None)
        for rel, text in extra:
            z.writestr(prefix + rel, text)
    os.replace(tmp, path)
    return path


def toolchain_system(toolchain):
    """(CMAKE_SYSTEM_NAME, CMAKE_SYSTEM_PROCESSOR) a toolchain file sets, None for one it leaves out."""
    with open(toolchain) as f:
        text = f.read()

    def value(name):
        m = re.search(rf"^\s*set\(\s*{name}\s+\"?([^\s\")]+)", text, re.M | re.I)
        return m.group(1) if m else None

    return value("CMAKE_SYSTEM_NAME"), value("CMAKE_SYSTEM_PROCESSOR")


def default_ext_suffix(py, system, processor):
    """CPython's EXT_SUFFIX for Python `py` on the toolchain's system and processor, or None when
    this script does not know it (then --python-ext-suffix must say)."""
    tag = f"{py[0]}{py[1]}"
    proc = (processor or "").lower()
    if system == "Linux" and proc in ("aarch64", "arm64", "x86_64", "amd64"):
        triplet = {"arm64": "aarch64", "amd64": "x86_64"}.get(proc, proc)
        return f".cpython-{tag}-{triplet}-linux-gnu.so"
    if system == "Darwin":
        return f".cpython-{tag}-darwin.so"
    if system == "Windows" and proc in ("amd64", "x86_64", "x64", "arm64", "aarch64"):
        return f".cp{tag}-win_{'arm64' if proc in ('arm64', 'aarch64') else 'amd64'}.pyd"
    return None


def python_include_version(include_dir):
    """(major, minor) that the Python headers in include_dir declare (patchlevel.h)."""
    path = os.path.join(include_dir, "patchlevel.h")
    if not os.path.isfile(os.path.join(include_dir, "Python.h")) or not os.path.isfile(path):
        raise PackageError(f"{include_dir} holds no Python headers (Python.h, patchlevel.h)")
    with open(path) as f:
        text = f.read()
    major = re.search(r"#define\s+PY_MAJOR_VERSION\s+(\d+)", text)
    minor = re.search(r"#define\s+PY_MINOR_VERSION\s+(\d+)", text)
    if not major or not minor:
        raise PackageError(f"{path} declares no PY_MAJOR_VERSION / PY_MINOR_VERSION")
    return int(major.group(1)), int(minor.group(1))


def cross_configure_command(toolchain, build_dir, include_dir, ext_suffix, generator=None, extra=()):
    """The cmake command line that configures the module's cross build: the toolchain, the
    target Python's headers and module suffix (pybind11 then runs no interpreter), portable
    kernels, no tests."""
    cmd = ["cmake", "-S", REPO, "-B", build_dir]
    if generator:
        cmd += ["-G", generator]
    cmd += [
        f"-DCMAKE_TOOLCHAIN_FILE={toolchain}",
        "-DCMAKE_BUILD_TYPE=Release",
        "-DMOTIONCLR_NATIVE_ARCH=OFF",
        "-DMOTIONCLR_BUILD_TESTS=OFF",
        "-DMOTIONCLR_BUILD_PYTHON=ON",
        f"-DPython3_INCLUDE_DIR={include_dir}",
        f"-DPYTHON_MODULE_EXTENSION={ext_suffix}",
        "-DPYTHON_MODULE_DEBUG_POSTFIX=",
        "-DPYTHON_IS_DEBUG=OFF",
    ]
    # pybind11 is header-only: the host's copy serves any target. The running Python's (pip's)
    # rather than whatever CMake finds first: a cross build needs one with cross-compiling
    # support, which Debian 12's 2.10 lacks (it insists on an interpreter).
    try:
        import pybind11

        cmd.append(f"-Dpybind11_DIR={pybind11.get_cmake_dir()}")
    except ImportError:
        pass
    return cmd + list(extra)


def native_flags_in_cache(build_dir):
    """The CMAKE_*_FLAGS* entries of a configured build that tune for the build machine."""
    path = os.path.join(build_dir, "CMakeCache.txt")
    if not os.path.isfile(path):
        return []
    with open(path) as f:
        lines = f.read().splitlines()
    return [ln for ln in lines if re.match(r"CMAKE_(C|CXX)_FLAGS", ln) and re.search(r"-m(arch|cpu)=native", ln)]


def cross_build(toolchain, py, include_dir=None, ext_suffix=None, build_dir=None, jobs=None, extra=(), run=None):
    """Configures and builds _motionclr for the toolchain's target and Python `py`; returns the
    folder of the built package (<build_dir>/python/motionclr)."""
    run = run or subprocess.run
    toolchain = os.path.abspath(toolchain)
    if not os.path.isfile(toolchain):
        raise PackageError(f"toolchain file not found: {toolchain}")
    system, processor = toolchain_system(toolchain)
    include_dir = os.path.abspath(include_dir or f"/usr/include/python{py[0]}.{py[1]}")
    found = python_include_version(include_dir)
    if found != py:
        raise PackageError(f"{include_dir} holds the headers of Python {found[0]}.{found[1]}, not {py[0]}.{py[1]}")
    ext_suffix = ext_suffix or default_ext_suffix(py, system, processor)
    if not ext_suffix:
        raise PackageError(
            f"no known module suffix for {system} {processor}: pass --python-ext-suffix "
            "(the target Python's sysconfig.get_config_var('EXT_SUFFIX'))"
        )
    name = os.path.splitext(os.path.basename(toolchain))[0]
    build_dir = os.path.abspath(build_dir or os.path.join(REPO, "build", "cross", f"{name}-cp{py[0]}{py[1]}"))
    # A configured folder keeps its generator; a new one gets Ninja when there is one.
    fresh = not os.path.isfile(os.path.join(build_dir, "CMakeCache.txt"))
    generator = "Ninja" if fresh and shutil.which("ninja") else None
    cmd = cross_configure_command(toolchain, build_dir, include_dir, ext_suffix, generator, extra)
    print("configure:", " ".join(cmd), flush=True)
    if run(cmd).returncode != 0:
        raise PackageError(f"cmake could not configure {build_dir} for {toolchain}")
    tuned = native_flags_in_cache(build_dir)
    if tuned:
        raise PackageError(f"{build_dir} tunes for the build machine ({tuned[0]}): the zip must run on any CPU")
    cmd = ["cmake", "--build", build_dir, "--target", "_motionclr", "-j", str(jobs or os.cpu_count() or 1)]
    print("build:", " ".join(cmd), flush=True)
    if run(cmd).returncode != 0:
        raise PackageError(f"the _motionclr build in {build_dir} failed")
    native_dir = os.path.join(build_dir, "python", "motionclr")
    so = native_abis(native_dir).get(py)
    if not so or not os.path.basename(so).endswith(ext_suffix):
        raise PackageError(f"{native_dir} has no _motionclr{ext_suffix} after the build")
    want = _PROCESSOR_ARCH.get((processor or "").lower())
    plat = binary_platform(so)
    if want and not plat.endswith("-" + want):
        raise PackageError(f"{so} is a {plat} binary, but {toolchain} targets {processor}")
    return native_dir


def build(native_dir, out_dir, legacy_python, extension_python, platform=None):
    abis = native_abis(native_dir)
    if not os.path.isfile(os.path.join(native_dir, "__init__.py")) or not abis:
        raise PackageError(f"no built native module in {native_dir} (build the _motionclr target first)")
    have = ", ".join(f"cp{a}{b}" for a, b in sorted(abis)) or "none"
    for what, py in (("legacy", legacy_python), ("extension", extension_python)):
        if py not in abis:
            raise PackageError(
                f"the {what} archive needs the native module for Python {py[0]}.{py[1]}, but {native_dir} has {have}: "
                f"build _motionclr with -DPython3_EXECUTABLE pointing at a Python {py[0]}.{py[1]}"
            )
    for py in {legacy_python, extension_python}:
        check_portable(abis[py])
    version = addon_version()
    manifest_text, fields = manifest_fields()
    if fields.get("version") != version:
        raise PackageError(f"blender_manifest.toml version {fields.get('version')} != bl_info version {version}")
    os.makedirs(out_dir, exist_ok=True)
    plat = platform or _platform()
    lp, ep = legacy_python, extension_python
    legacy = _write_zip(
        os.path.join(out_dir, f"{MODULE_NAME}-{version}-legacy-cp{lp[0]}{lp[1]}-{plat}.zip"),
        MODULE_NAME + "/",
        _files(abis[lp], native_dir),
    )
    extension = _write_zip(
        os.path.join(out_dir, f"{fields['id']}-{version}-extension-cp{ep[0]}{ep[1]}-{plat}.zip"),
        "",
        _files(abis[ep], native_dir),
        extra=(("blender_manifest.toml", manifest_text),),
    )
    return legacy, extension


def main(argv=None):
    p = argparse.ArgumentParser(description="Build the legacy and extension zips of the MotionCLR add-on")
    # The same build the add-on loads from a checkout (addon/native.py): $MOTIONCLR_PYTHON_DIR, else build/python.
    default_native = os.path.join(
        os.environ.get("MOTIONCLR_PYTHON_DIR") or os.path.join(REPO, "build", "python"), "motionclr"
    )
    p.add_argument("--native-dir", default=default_native)
    p.add_argument("--out", default=os.path.join(REPO, "build", "dist"))
    p.add_argument("--blender", default=shutil.which("blender") or "blender", help="Blender the legacy zip targets")
    p.add_argument("--legacy-python", help="X.Y instead of asking --blender")
    p.add_argument("--extension-python", help="X.Y; default: the Python of the oldest series the manifest allows")
    cross = p.add_argument_group("building for another platform first (docs/building.md)")
    cross.add_argument("--build-for", metavar="TOOLCHAIN.cmake", help="CMake toolchain file of the target")
    cross.add_argument("--target-python", metavar="X.Y", help="the target Blender's Python (both zips)")
    cross.add_argument("--python-include", metavar="DIR", help="its headers (default /usr/include/pythonX.Y)")
    cross.add_argument(
        "--python-ext-suffix", metavar="SUFFIX", help="its EXT_SUFFIX, e.g. .cpython-311-aarch64-linux-gnu.so"
    )
    cross.add_argument("--build-dir", help="default build/cross/<toolchain>-cp<XY>")
    cross.add_argument("--jobs", type=int, help="parallel compile jobs (default: every core)")
    cross.add_argument("--cmake-arg", action="append", default=[], help="one more argument for the configure step")
    args = p.parse_args(argv)
    if args.build_for:
        return main_cross(p, args)
    for flag in ("target_python", "python_include", "python_ext_suffix", "build_dir", "jobs"):
        if getattr(args, flag) is not None:
            p.error(f"--{flag.replace('_', '-')} goes with --build-for")
    try:
        if args.legacy_python:
            legacy_py = tuple(int(x) for x in args.legacy_python.split("."))
        else:
            legacy_py, series, imported = blender_python(args.blender, os.path.abspath(args.native_dir))
            print(
                f"legacy target: Blender {series[0]}.{series[1]} at {args.blender}, Python {legacy_py[0]}.{legacy_py[1]}"
            )
            if imported != "ok" and legacy_py in native_abis(args.native_dir):
                raise PackageError(f"Blender {series[0]}.{series[1]} cannot load {args.native_dir}: {imported}")
        if args.extension_python:
            ext_py = tuple(int(x) for x in args.extension_python.split("."))
        else:
            _, fields = manifest_fields()
            lo = tuple(int(x) for x in fields["blender_version_min"].split(".")[:2])
            ext_py = BLENDER_PYTHON[lo]
        legacy, extension = build(args.native_dir, args.out, legacy_py, ext_py)
    except PackageError as exc:
        print(f"package_addon: error: {exc}", file=sys.stderr)
        return 1
    return _report_written(legacy, extension)


def _report_written(*paths):
    for path in paths:
        print(f"wrote {path} ({os.path.getsize(path) / 1e6:.1f} MB)")
    return 0


def main_cross(p, args):
    """--build-for: build the module for the toolchain's target, then pack it (one Python)."""
    if not args.target_python or not re.fullmatch(r"\d+\.\d+", args.target_python):
        p.error("--build-for needs --target-python X.Y (the Python of the Blender the zips are for)")
    py = tuple(int(x) for x in args.target_python.split("."))
    for flag in ("legacy_python", "extension_python"):
        given = getattr(args, flag)
        if given and tuple(int(x) for x in given.split(".")) != py:
            p.error(f"--{flag.replace('_', '-')} {given}: a cross build makes one module, for --target-python")
    if args.native_dir != p.get_default("native_dir"):
        p.error("--native-dir and --build-for exclude each other (the build makes its own)")
    try:
        native_dir = cross_build(args.build_for, py, args.python_include, args.python_ext_suffix, args.build_dir,
                                 args.jobs, args.cmake_arg)  # fmt: skip
        plat = binary_platform(native_abis(native_dir)[py])
        print(f"target: {plat}, Python {py[0]}.{py[1]} ({native_dir})")
        legacy, extension = build(native_dir, args.out, py, py, platform=plat)
    except PackageError as exc:
        print(f"package_addon: error: {exc}", file=sys.stderr)
        return 1
    return _report_written(legacy, extension)


if __name__ == "__main__":
    sys.exit(main())
