"""training/interpolate.py: blending two exported models weight by weight."""

import numpy as np
import pytest
import torch
from conftest import randomize

from training.interpolate import interpolate
from training.model.io import export_model, load_exported
from training.model.motionclr import MotionCLR


@pytest.fixture()
def pair(small_model_file, tmp_path):
    base_path, base, mean, std = small_model_file
    tuned = randomize(MotionCLR(base.cfg).eval(), seed=1)
    tuned_path = tmp_path / "tuned.safetensors"
    export_model(tuned, tuned_path, mean + 0.01, std, "f32", {"model_name": "tuned"})
    return base_path, tuned_path


def test_the_ends_are_the_two_files_and_the_middle_is_their_mean(pair, tmp_path):
    base_path, tuned_path = pair
    base, *_ = load_exported(base_path)
    tuned, tuned_mean, _, _ = load_exported(tuned_path)
    for alpha, want in ((0.0, base), (1.0, tuned)):
        model, mean, _, meta = interpolate(base_path, tuned_path, alpha)
        for k, v in model.state_dict().items():
            assert torch.equal(v, want.state_dict()[k]), (alpha, k)
        assert np.array_equal(mean, tuned_mean) and '"alpha": ' in meta["interpolated_from"]
    half, *_ = interpolate(base_path, tuned_path, 0.5)
    k = "unet.final_conv.1.weight" if "unet.final_conv.1.weight" in half.state_dict() else next(iter(half.state_dict()))
    expect = 0.5 * (base.state_dict()[k] + tuned.state_dict()[k])
    assert torch.allclose(half.state_dict()[k], expect, atol=1e-7)


def test_files_that_cannot_be_blended_are_refused(pair, tmp_path):
    base_path, tuned_path = pair
    with pytest.raises(ValueError, match="alpha"):
        interpolate(base_path, tuned_path, 1.5)
    base, _, _, _ = load_exported(base_path)
    cfg = type(base.cfg)(**{**base.cfg.__dict__, "base_dim": 16})
    other = tmp_path / "other.safetensors"
    export_model(randomize(MotionCLR(cfg).eval()), other)
    with pytest.raises(ValueError, match="different configs"):
        interpolate(base_path, other, 0.5)
