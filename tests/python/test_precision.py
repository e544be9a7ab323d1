"""The engine's reduced-precision compute path (`precision="bf16"`, core/precision.h): guided
generations in bf16 stay close to the float32 ones, on the MiniLM path (the trained default model
and a small random one) and on the CLIP path of a converted official-layout checkpoint; the
default is float32 and bad values are refused.

Errors are normalised squared errors of the sampler's output (sum of squared differences over
the float32 output's sum of squares). Measured (docs/official-model.md, "Choosing the precision"):

    trained default model, 196 frames, 10 steps          8.6e-5   bound 1e-3
    small random MiniLM model, 64 frames, 10 steps       3.6e-4   bound 5e-3
    small random CLIP model (f16 file), one step         1.1e-4   bound 2e-3
    small random CLIP model (f16 file), 10 steps SDE     2.4e-2   bound 0.2

Random weights amplify rounding over a run far more than trained ones (PyTorch's own bf16
autocast measures 4.0e-2 on a 10-step run of the same CLIP model, 3.0e-4 on one step). A result identical to
float32 (the option ignored) fails, and so does a broken product (error near 1).
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from training.model.clip_text import SHARED_VOCAB

DEFAULT_MODEL = pathlib.Path(__file__).resolve().parents[2] / "models" / "motionclr-default.safetensors"
PROMPTS = ["a person walks forward, then waves the right hand.", "someone jumps twice!"]


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


def bf16_error(engine, prompts, **kw) -> float:
    fp32 = engine.generate(prompts, precision="fp32", **kw)["normalized"]
    bf16 = engine.generate(prompts, precision="bf16", **kw)
    assert np.isfinite(bf16["joints"]).all()
    return nmse(bf16["normalized"], fp32)


def test_trained_model_bf16_matches_fp32(motionclr_module, minilm_path):
    if not DEFAULT_MODEL.is_file():
        pytest.fail(f"{DEFAULT_MODEL} is missing")
    engine = motionclr_module.Engine(str(DEFAULT_MODEL))
    err = bf16_error(engine, PROMPTS, frames=196, seed=3, steps=10, sampler="dpmpp", threads=2)
    print(f"default model, 196 frames, 10 steps: bf16 vs fp32 NMSE {err:.3g}")
    assert 0.0 < err < 1e-3


def test_random_minilm_model_bf16_matches_fp32(motionclr_module, small_model_file):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    kw = dict(frames=64, seed=3, steps=10, sampler="dpmpp", guidance=2.5, threads=2)
    default = engine.generate(PROMPTS, **kw)["normalized"]
    fp32 = engine.generate(PROMPTS, precision="fp32", **kw)["normalized"]
    bf16 = engine.generate(PROMPTS, precision="bf16", **kw)["normalized"]
    assert np.array_equal(default, fp32)  # float32 is the default
    err = nmse(bf16, fp32)
    print(f"small random MiniLM model, 64 frames, 10 steps: bf16 vs fp32 NMSE {err:.3g}")
    assert 0.0 < err < 5e-3
    # bf16 runs are as deterministic as float32 ones, for any thread count.
    again = engine.generate(PROMPTS, precision="bf16", **{**kw, "threads": 1})["normalized"]
    assert np.array_equal(again, bf16)


def test_unknown_precision_is_refused(motionclr_module, small_model_file):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    for bad in ("fp16", "BF16", ""):
        with pytest.raises(motionclr_module.Error, match="choose fp32 or bf16"):
            engine.generate("a person walks.", frames=40, steps=1, precision=bad)


@pytest.mark.skipif(not SHARED_VOCAB.is_file(), reason=f"CLIP vocabulary {SHARED_VOCAB} is absent")
def test_clip_path_runs_in_bf16(motionclr_module, tmp_path):
    from training import convert_official as co
    from training import make_official_checkpoint as mk

    ckpt = mk.write(tmp_path / "release", size="small", seed=5)
    model = tmp_path / "small-f16.safetensors"
    co.convert(ckpt, tmp_path / "release" / "meta", model, fp16=True)
    engine = motionclr_module.Engine(str(model))
    prompts = ["a man jumps.", "a person waves with both hands"]
    kw = dict(frames=48, seed=1, guidance=2.5, threads=2)  # sampler: the file's dpmpp-sde
    one = bf16_error(engine, prompts, steps=1, **kw)
    run = bf16_error(engine, prompts, steps=10, **kw)
    print(f"small random CLIP model (f16 file), 48 frames: bf16 vs fp32 NMSE one step {one:.3g}, 10 steps {run:.3g}")
    assert 0.0 < one < 2e-3
    assert 0.0 < run < 0.2
