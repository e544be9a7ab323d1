"""Runtime CPU dispatch (docs/cpu-dispatch.md): the built module and the add-on zip built from it
run with every kernel family this CPU has, forced with MOTIONCLR_KERNEL, and agree with the
default choice (NMSE <= 1e-6; bit for bit when the forced family is the default); the native
suite's PyTorch-fixture tests pass under each forced family; unknown or unrunnable families are
refused with a message; the packaging script refuses a -march=native build.

Each kernel runs in its own process: the family is chosen once per process.
"""

import os
import pathlib
import re
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
BUILD_PY = REPO / "build" / "python"
MODEL = REPO / "models" / "motionclr-default.safetensors"
TESTS_BIN = REPO / "build" / "bin" / "motionclr_tests"
ALL_FAMILIES = ("generic", "neon", "avx2", "avx512", "avx512bf16", "amx")

# One generation, its normalised features saved to argv[2]; argv[1] is the model.
GENERATE = """
import json, sys
import numpy as np
import motionclr
k = motionclr.cpu_kernel()
e = motionclr.Engine(sys.argv[1])
out = e.generate("a person walks forward, then waves the right hand.", frames=60, steps=4, seed=3,
                 threads=2)
np.save(sys.argv[2], np.asarray(out["normalized"], np.float32))
print("CPU " + json.dumps(k))
"""


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


def run_py(code, *args, kernel=None, path=BUILD_PY, timeout=300):
    env = {k: v for k, v in os.environ.items() if k != "MOTIONCLR_KERNEL"}
    env["PYTHONPATH"] = str(path)
    if kernel is not None:
        env["MOTIONCLR_KERNEL"] = kernel
    return subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout
    )


def cpu_report(stdout):
    import json

    m = re.search(r"^CPU (.*)$", stdout, re.M)
    assert m, stdout
    return json.loads(m.group(1))


@pytest.fixture(scope="module")
def cpu(motionclr_module):
    r = run_py("import json, motionclr; print('CPU ' + json.dumps(motionclr.cpu_kernel()))")
    assert r.returncode == 0, r.stderr
    info = cpu_report(r.stdout)
    print(f"cpu: {' '.join(info['features'])}; kernels: {info['available']}; default {info['kernel']}")
    return info


@pytest.fixture(scope="module")
def default_run(cpu, tmp_path_factory):
    if not MODEL.is_file():
        pytest.skip(f"{MODEL} is missing")
    out = tmp_path_factory.mktemp("kernels") / "default.npy"
    r = run_py(GENERATE, MODEL, out)
    assert r.returncode == 0, r.stderr
    return np.load(out)


def test_default_is_the_best_family_the_cpu_runs(cpu):
    assert cpu["chosen_by"] == "cpuid"
    assert cpu["available"][0] == "generic"
    assert cpu["kernel"] == cpu["available"][-1]
    assert cpu["build"] in ("portable", "native")  # native: a MOTIONCLR_NATIVE_ARCH=ON build
    if "avx512f" not in cpu["features"]:  # e.g. this AVX2-only machine: never an AVX-512 family
        assert not any(k.startswith("avx512") for k in cpu["available"])
    if "avx2" in cpu["features"] and "fma" in cpu["features"]:
        assert "avx2" in cpu["available"]
    assert "amx" not in cpu["available"]  # detected, but no family yet


def test_unknown_and_unrunnable_families_are_refused(cpu):
    probe = "import motionclr\ntry:\n    motionclr.cpu_kernel()\nexcept motionclr.Error as e:\n    print('ERR', e)\n"
    r = run_py(probe, kernel="sse9")
    assert r.returncode == 0, r.stderr
    assert "ERR MOTIONCLR_KERNEL=sse9 is not a kernel family" in r.stdout
    missing = [k for k in ALL_FAMILIES if k not in cpu["available"]]
    assert "amx" in missing
    for k in missing:
        r = run_py(probe, kernel=k)
        assert r.returncode == 0, r.stderr
        assert f"ERR MOTIONCLR_KERNEL={k} cannot be used" in r.stdout, r.stdout
        assert "kernels available here: " + ", ".join(cpu["available"]) in r.stdout
    # Loading a model reports the same refusal instead of running another family.
    r = run_py(f"import motionclr\nmotionclr.Engine({str(MODEL)!r})", kernel=missing[0])
    assert r.returncode != 0 and f"MOTIONCLR_KERNEL={missing[0]} cannot be used" in r.stderr


def test_every_runnable_family_agrees_with_the_default(cpu, default_run, tmp_path):
    for k in cpu["available"]:
        out = tmp_path / f"{k}.npy"
        r = run_py(GENERATE, MODEL, out, kernel=k)
        assert r.returncode == 0, r.stderr
        rep = cpu_report(r.stdout)
        assert rep["kernel"] == k and rep["chosen_by"] == "MOTIONCLR_KERNEL"
        got = np.load(out)
        err = nmse(got, default_run)
        print(f"{k}: NMSE vs default ({cpu['kernel']}) {err:.3e}")
        assert err <= 1e-6, k
        if k == cpu["kernel"]:
            assert np.array_equal(got, default_run)


@pytest.mark.skipif(not TESTS_BIN.is_file(), reason="build/bin/motionclr_tests is not built")
def test_native_fixture_tests_pass_under_every_family(cpu):
    # The PyTorch-fixture comparisons of the ops and the small model, at the suite's tolerances.
    flt = "OpsFixture.*:OpsGemm.*:ModelSmall.Forwards:ModelSmall.Blocks:PrecisionBf16.*:Dispatch.*"
    for k in cpu["available"]:
        if k == cpu["kernel"]:
            continue  # the whole suite runs with the default
        env = dict(os.environ, MOTIONCLR_KERNEL=k)
        r = subprocess.run(
            [str(TESTS_BIN), f"--gtest_filter={flt}", "--gtest_brief=1"],
            capture_output=True,
            text=True,
            env=env,
            timeout=900,
        )
        assert r.returncode == 0, f"{k}:\n{r.stdout[-3000:]}{r.stderr[-2000:]}"
        assert f"active: {k} (MOTIONCLR_KERNEL)" in r.stdout


def _fake_module(folder, marker):
    folder.mkdir()
    (folder / "__init__.py").write_text("")
    tag = f"cpython-{sys.version_info[0]}{sys.version_info[1]}"
    (folder / f"_motionclr.{tag}-x86_64-linux-gnu.so").write_bytes(b"\x7fELF..." + marker + b"...")
    return folder


def test_packaging_refuses_a_native_build(tmp_path):
    py = f"{sys.version_info[0]}.{sys.version_info[1]}"
    script = REPO / "native" / "tools" / "package_addon.py"
    for marker, words in (
        (b"MOTIONCLR_BUILD_TARGET=native", "was built with -march=native"),
        (b"", "predates the runtime CPU dispatch"),
    ):
        d = _fake_module(tmp_path / f"m{len(marker)}", marker)
        r = subprocess.run(
            [sys.executable, str(script), "--native-dir", str(d), "--out", str(tmp_path / "dist"),
             "--legacy-python", py, "--extension-python", py],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert r.returncode == 1 and words in r.stderr, r.stderr


def test_packaged_zip_runs_every_family(cpu, default_run, tmp_path):
    """The extension zip built from this build: its motionclr package and model, each family
    forced (the zip that artists install is this one build, whatever their CPU)."""
    if cpu["build"] != "portable":
        pytest.skip("a MOTIONCLR_NATIVE_ARCH=ON build: package_addon.py refuses it (tested above)")
    py = f"{sys.version_info[0]}.{sys.version_info[1]}"
    dist = tmp_path / "dist"
    r = subprocess.run(
        [sys.executable, str(REPO / "native" / "tools" / "package_addon.py"), "--native-dir",
         str(BUILD_PY / "motionclr"), "--out", str(dist), "--legacy-python", py, "--extension-python", py],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    (ext,) = [p for p in dist.iterdir() if "-extension-" in p.name]
    root = tmp_path / "unzipped"
    with zipfile.ZipFile(ext) as z:
        z.extractall(root)
    model = root / "models" / MODEL.name
    assert model.is_file()
    # Only the zip's own files: a copy of the package folder away from the checkout's build.
    isolated = tmp_path / "isolated"
    shutil.copytree(root / "motionclr", isolated / "motionclr")
    for k in cpu["available"]:
        out = tmp_path / f"zip-{k}.npy"
        r = run_py(GENERATE, model, out, kernel=k, path=isolated)
        assert r.returncode == 0, r.stderr
        rep = cpu_report(r.stdout)
        assert rep["kernel"] == k and rep["build"] == "portable"
        err = nmse(np.load(out), default_run)
        print(f"zip, {k}: NMSE vs the built module's default {err:.3e}")
        assert err <= 1e-6, k
