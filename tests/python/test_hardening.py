"""Issue 17 from the outside: the CLI and the Python module never crash, never leave a half take,
and refuse every input they cannot honour with one message naming it (docs/inputs.md).
The library-level cases are in tests/native/test_hardening.cpp."""

import importlib.util
import json
import math
import os
import pathlib
import shutil
import signal
import struct
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "motionclr-default.safetensors"
PROMPT = "a person walks forward, then waves the right hand."


@pytest.fixture(scope="module")
def mc(motionclr_module):
    return motionclr_module


@pytest.fixture(scope="module")
def engine(mc):
    return mc.Engine(str(MODEL))


@pytest.fixture(scope="module")
def cli(mc):
    path = pathlib.Path(mc.__file__).resolve().parents[2] / "bin" / "motionclr"
    assert path.is_file(), f"{path} is missing: build first"
    return str(path)


def run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


def with_config(tmp_path, name, **changes):
    """A copy of the default model whose metadata config has `changes`, beside a link to the
    text encoder (the data section is copied unchanged; only the header is rewritten)."""
    raw = MODEL.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    config = json.loads(header["__metadata__"]["config"])
    config.update(changes)
    header["__metadata__"]["config"] = json.dumps(config)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    folder = tmp_path / name
    folder.mkdir()
    out = folder / "m.safetensors"
    out.write_bytes(struct.pack("<Q", len(text)) + text + raw[8 + n :])
    (folder / "minilm-l6-v2.safetensors").symlink_to(REPO / "models" / "minilm-l6-v2.safetensors")
    return out


# ---- 1. host crashes -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"fps": 0}, "fps must be in [1, 1000], got 0"),
        ({"max_frames": 0}, "max_frames must be in [20, 10000], got 0"),
        ({"max_frames": 2000000000}, "max_frames must be in [20, 10000]"),
        ({"text_layers": 2**31 - 1}, "text_layers must be in [0, 64]"),
        ({"pe_len": 1}, "pe_len must be in [1000,"),
    ],
)
def test_bad_config_is_an_error_in_cli_and_python(mc, cli, tmp_path, changes, message):
    model = with_config(tmp_path, "bad", **changes)
    with pytest.raises(mc.Error, match=message.replace("[", r"\[").replace("]", r"\]")):
        mc.Engine(str(model))
    r = run([cli, "generate", "--model", str(model), "--prompt", PROMPT, "--out", str(tmp_path / "o.npy")])
    assert r.returncode == 2, (r.returncode, r.stderr)  # not -SIGFPE
    assert message in r.stderr


def test_deep_plans_are_errors(mc, engine, cli, tmp_path):
    for text in ["[" * 300000 + "]" * 300000, '{"type": "emphasize", "word": ' + "[" * 100000 + "]" * 100000 + "}"]:
        with pytest.raises(mc.Error, match="nested more than"):
            engine.generate(PROMPT, frames=20, steps=1, edits=text)
        plan = tmp_path / "deep.json"
        plan.write_text(text)
        r = run([cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--out", str(tmp_path / "o.npy"),
                 "--edit-json", str(plan)])  # fmt: skip
        assert r.returncode == 2 and "nested more than" in r.stderr, (r.returncode, r.stderr[-300:])


# ---- 2. half files ---------------------------------------------------------------------------


def test_killed_cli_write_keeps_the_previous_take(cli, tmp_path):
    out = tmp_path / "take.bvh"
    base = [cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--frames", "120", "--steps", "1",
            "--out", str(out)]  # fmt: skip
    r = run([*base, "--seed", "1"])
    assert r.returncode == 0, r.stderr
    previous = out.read_bytes()
    assert len(previous) > 40000
    # The writer stops after 16 KB of the new take (a test hook of the write helper) and is
    # killed there, as a crash or a kill -9 would stop it.
    env = dict(os.environ, MOTIONCLR_TEST_WRITE_STALL_AFTER="16384")
    proc = subprocess.Popen([*base, "--seed", "2"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        while True:
            temps = [p for p in tmp_path.iterdir() if p.name.startswith(".take.bvh.") and p.name.endswith(".tmp")]
            if temps and temps[0].stat().st_size >= 16384:
                break
            assert proc.poll() is None, f"the writer ended before the hook: {proc.stderr.read()}"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert out.read_bytes() == previous  # the old take, whole, under its name
    # The next write removes the killed writer's temporary file and completes.
    r = run([*base, "--seed", "2"])
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() != previous and out.read_bytes().startswith(b"HIERARCHY")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.bvh"]


def test_full_disk_keeps_the_previous_npy(cli, tmp_path):
    out = tmp_path / "take.npy"
    out.write_bytes(b"previous")
    env = dict(os.environ, MOTIONCLR_TEST_WRITE_FAIL_AFTER="4096")
    r = run([cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--frames", "60", "--steps", "1",
             "--out", str(out)], env=env)  # fmt: skip
    assert r.returncode == 2 and "write failed" in r.stderr, r.stderr
    assert out.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.npy"]


def load_atomic_io():
    spec = importlib.util.spec_from_file_location("atomic_io", REPO / "addon" / "atomic_io.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_addon_writer_keeps_the_previous_take(tmp_path, monkeypatch):
    atomic_io = load_atomic_io()
    path = tmp_path / "OUT.npy"
    atomic_io.save_npy(path, np.arange(6, dtype=np.float32).reshape(2, 3))
    assert np.load(path).tolist() == [[0, 1, 2], [3, 4, 5]]
    assert oct(path.stat().st_mode & 0o777) == oct(0o666 & ~_umask())  # not mkstemp's 0600
    previous = path.read_bytes()

    def no_space(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic_io.os, "fsync", no_space)
    with pytest.raises(OSError):
        atomic_io.save_npy(path, np.zeros((1000, 22, 3), np.float32))
    monkeypatch.undo()
    assert path.read_bytes() == previous
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OUT.npy"]
    # A killed writer's temporary file is swept at the next write; a live one is left alone.
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".OUT.npy.{dead.pid}-abcd.tmp"
    live = tmp_path / f".OUT.npy.{os.getppid()}-abcd.tmp"
    stale.write_bytes(b"half")
    live.write_bytes(b"half")
    atomic_io.write_text(path, "new")
    assert path.read_text() == "new" and not stale.exists() and live.exists()


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ---- 3. knobs silently ignored ---------------------------------------------------------------


def test_occurrence_is_honoured(mc, engine):
    prompt = "a person waves, then waves again."
    for occ in (1, -1):
        plan = {"type": "emphasize", "word": "waves", "weight": 0.5, "occurrence": occ}
        assert mc._motionclr.edit_plan(plan)["edits"][0]["occurrence"] == occ
    take = {
        occ: engine.generate(prompt, frames=40, steps=2, seed=3,
                             edits={"type": "emphasize", "word": "waves", "weight": 0.5, "occurrence": occ})["joints"]
        for occ in (0, 1, -1)
    }  # fmt: skip
    assert not np.array_equal(take[0], take[1])
    assert not np.array_equal(take[0], take[-1])
    assert not np.array_equal(take[1], take[-1])


def test_cli_rejects_unknown_options(cli, tmp_path):
    out = tmp_path / "o.npy"
    r = run([cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--out", str(out), "--frame", "40",
             "--guidence", "5"])  # fmt: skip
    assert r.returncode == 2
    assert "unknown option --frame for 'generate' (did you mean --frames?)" in r.stderr
    assert not out.exists()
    r = run([cli, "info", "--model", str(MODEL), "--prompt", "x"])
    assert r.returncode == 2 and "unknown option --prompt for 'info'" in r.stderr


@pytest.mark.parametrize(
    "edit, message",
    [
        ({"type": "emphasize", "word": "waves", "weight": 1, "steps": [3, 1]}, "end 1 is before begin 3"),
        ({"type": "emphasize", "word": "waves", "weight": 1, "frames": [500, 900]}, "starts after the clip"),
        ({"type": "emphasize", "word": "waves", "weight": float("nan")}, "NaN or infinite"),
        ({"type": "emphasize", "word": "waves", "weight": 1e300}, "too large"),
    ],
)
def test_ranges_and_numbers_are_checked_before_the_run(mc, engine, edit, message):
    with pytest.raises(mc.Error, match=message):
        engine.generate(PROMPT, frames=120, steps=4, edits=edit)


# ---- 4. late or foreign errors ---------------------------------------------------------------


def test_emphasize_nan_and_overflow_in_the_cli(cli, tmp_path):
    for spec in ("waves=nan", "waves=inf", "waves=1e39"):
        r = run([cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--out", str(tmp_path / "o.npy"),
                 "--emphasize", spec])  # fmt: skip
        assert r.returncode == 2 and "the weight is not a finite number" in r.stderr, r.stderr


def test_plan_number_beyond_double(mc, engine):
    with pytest.raises(mc.Error, match="a number is out of range"):
        engine.generate(PROMPT, frames=20, steps=1, edits='{"type": "emphasize", "word": "waves", "weight": 1e999}')


@pytest.mark.parametrize(
    "prompts, message",
    [
        (None, "prompts must be a str or a list of str, got NoneType"),
        (b"a person walks", "prompts must be a str or a list of str, got bytes"),
        ([PROMPT, None], r"prompts\[1\] must be a str, got NoneType"),
        ([b"a person walks"], r"prompts\[0\] must be a str, got bytes"),
        ("a person \ud800 walks", "not valid Unicode text"),
        ("\x00\u200b\x01\x7f", "the prompt has no words"),
    ],
)
def test_python_type_errors_are_motionclr_errors(mc, engine, prompts, message):
    with pytest.raises(mc.Error, match=message):
        engine.generate(prompts, frames=20, steps=1)


def test_other_python_arguments(mc, engine):
    with pytest.raises(mc.Error, match=r"seed must be in \[0, 18446744073709551615\], got -1"):
        engine.generate(PROMPT, frames=20, steps=1, seed=-1)
    with pytest.raises(mc.Error, match="seed must be an integer, got float"):
        engine.generate(PROMPT, frames=20, steps=1, seed=1.5)
    with pytest.raises(mc.Error, match="not valid Unicode"):
        engine.tokenize("\udcff")
    with pytest.raises(mc.Error, match="edits: cannot be read"):
        engine.generate(PROMPT, frames=20, steps=1, edits={"type": "emphasize", "word": object()})
    with pytest.raises(mc.Error, match="model must be a path"):
        mc.Engine(None)


def test_nul_in_a_model_path(mc, tmp_path):
    # "<real model>\0anything" used to open the real model.
    with pytest.raises(mc.Error, match="NUL"):
        mc.Engine(str(MODEL) + "\0.bak")


def test_seeds_reproduce_across_python_and_cli(engine, cli, tmp_path):
    seed = 2**63 + 12345  # beyond int32 and int64
    out = tmp_path / "s.npy"
    r = run([cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--frames", "40", "--steps", "2",
             "--seed", str(seed), "--out", str(out)])  # fmt: skip
    assert r.returncode == 0, r.stderr
    direct = engine.generate(PROMPT, frames=40, steps=2, seed=seed)["joints"][0]
    np.testing.assert_array_equal(np.load(out), direct)
    r = run([cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--seed", "-1", "--out", str(out)])
    assert r.returncode == 2 and "--seed expects an integer in [0, 18446744073709551615]" in r.stderr


# ---- 6. locale -------------------------------------------------------------------------------


def test_comma_decimal_locale_loads_the_bundled_model(mc, tmp_path):
    """glibc reads LOCPATH, so a de_DE locale compiled into a temporary folder stands in for a host
    application that set one (Blender forces the C locale; other hosts do not)."""
    localedef = shutil.which("localedef")
    if localedef is None:
        pytest.skip("localedef is not installed")
    locales = tmp_path / "locales"
    locales.mkdir()
    r = run([localedef, "-i", "de_DE", "-f", "UTF-8", str(locales / "de_DE.UTF-8")])
    if not (locales / "de_DE.UTF-8").exists():
        pytest.skip(f"cannot compile the de_DE locale: {r.stderr[-200:]}")
    code = (
        "import locale, motionclr, sys\n"
        "locale.setlocale(locale.LC_NUMERIC, 'de_DE.UTF-8')\n"
        "assert locale.localeconv()['decimal_point'] == ','\n"
        f"e = motionclr.Engine({str(MODEL)!r})\n"
        "print(e.default_guidance)\n"
    )
    env = dict(os.environ, LOCPATH=str(locales), PYTHONPATH=os.pathsep.join(sys.path))
    r = run([sys.executable, "-c", code], env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert math.isclose(float(r.stdout.strip()), 1.25, rel_tol=1e-6)


# ---- 7. resources and security ---------------------------------------------------------------


def test_threads_are_capped_with_a_warning(mc, engine, cli, tmp_path):
    with pytest.warns(RuntimeWarning, match="threads 100000 is more than"):
        out = engine.generate(PROMPT, frames=20, steps=1, threads=100000)
    assert out["warnings"] and "using" in out["warnings"][0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        capped = engine.generate(PROMPT, frames=20, steps=1, threads=0)["joints"]
    np.testing.assert_array_equal(out["joints"], capped)
    r = run([cli, "generate", "--model", str(MODEL), "--prompt", PROMPT, "--frames", "20", "--steps", "1",
             "--threads", "100000", "--out", str(tmp_path / "t.npy")])  # fmt: skip
    assert r.returncode == 0 and "warning: threads 100000 is more than" in r.stderr
    with pytest.raises(mc.Error, match="threads must be >= 0"):
        engine.generate(PROMPT, frames=20, steps=1, threads=-3)


def test_bench_runs_no_shell(cli, tmp_path):
    """A model path with $(...) in its name reaches the reference as one argument, unexpanded."""
    folder = tmp_path / "m"
    folder.mkdir()
    model = folder / "x$(touch PWNED)`touch PWNED2`.safetensors"
    model.symlink_to(MODEL)
    (folder / "minilm-l6-v2.safetensors").symlink_to(REPO / "models" / "minilm-l6-v2.safetensors")
    argv_file = tmp_path / "argv.json"
    fake = tmp_path / "fake_python"
    fake.write_text(
        "#!" + sys.executable + "\nimport json, sys\n"
        f"json.dump(sys.argv[1:], open({str(argv_file)!r}, 'w'))\n"
        "print(json.dumps({'torch_s': 1.0}))\n"
    )
    fake.chmod(0o755)
    r = run([cli, "bench", "--model", str(model), "--frames", "20", "--steps", "1", "--threads", "1",
             "--vs-torch", "--python", str(fake)], cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    argv = json.loads(argv_file.read_text())
    assert argv[:4] == ["-m", "training.bench_torch", "--model", str(model)]
    assert not (tmp_path / "PWNED").exists() and not (tmp_path / "PWNED2").exists()


def test_converted_text_encoder_is_world_readable(tmp_path):
    pytest.importorskip("safetensors")
    from training.convert_minilm import convert

    out = convert(tmp_path / "minilm.safetensors")
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask()


def test_integer_arguments(mc, engine):
    a = engine.generate(PROMPT, frames=np.int64(20), steps=np.int32(1), seed=np.uint64(7), threads=np.int8(1))
    b = engine.generate(PROMPT, frames=20, steps=1, seed=7, threads=1)
    np.testing.assert_array_equal(a["joints"], b["joints"])
    for kw, message in (
        ({"frames": None}, "frames must be an integer, got NoneType"),
        ({"frames": 20.0}, "frames must be an integer, got float"),
        ({"frames": 2**40}, r"frames must be in \[-2147483648, 2147483647\]"),
        ({"steps": True}, "steps must be an integer, got bool"),
        ({"threads": "2"}, "threads must be an integer, got str"),
    ):
        with pytest.raises(mc.Error, match=message):
            engine.generate(PROMPT, **{"frames": 20, "steps": 1, **kw})


def test_capture_filters_are_checked(mc, engine):
    with pytest.raises(mc.Error, match="capture layer 99 is not a layer"):
        engine.generate(PROMPT, frames=20, steps=1, capture_attention=True, capture_layers=[99])
    with pytest.raises(mc.Error, match="capture step 3 is not a step of this run"):
        engine.generate(PROMPT, frames=20, steps=2, capture_attention=True, capture_steps=[3])
