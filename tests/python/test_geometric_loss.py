"""The training's geometric losses (training/losses.py) and the frame-0 crop rule.

The PyTorch joint recovery must equal the NumPy one the evaluator and dataset tests trust, or the
losses would push towards the wrong motion.
"""

import pathlib
import random

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from training.data import skeleton  # noqa: E402
from training.data.datasets import MotionTextDataset  # noqa: E402
from training.losses import features_to_joints, geometric_losses  # noqa: E402

GOLDEN = pathlib.Path(__file__).resolve().parents[3] / "shared" / "data" / "humanml3d"


def _golden() -> list:
    files = sorted((GOLDEN / "new_joint_vecs").glob("*.npy"))
    if not files:
        pytest.skip(f"{GOLDEN} is absent: this test needs ../shared next to the repository")
    return [np.load(f) for f in files]


def test_torch_recovery_equals_numpy_on_golden_samples():
    for f in _golden():
        want = skeleton.features_to_joints(f)
        got = features_to_joints(torch.tensor(f, dtype=torch.float64)[None])[0].numpy()
        assert np.abs(got - want).max() < 1e-12


def _batch(seed=0, b=3, t=40):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, t, 263, generator=g, dtype=torch.float64)
    mean = torch.zeros(263, dtype=torch.float64)
    std = torch.full((263,), 0.02, dtype=torch.float64)
    std[259:] = 1.0
    x[..., 259:] = (torch.rand(b, t, 4, generator=g, dtype=torch.float64) > 0.5).double()
    return x, mean, std


def test_velocity_loss_is_zero_for_the_target_and_grows_with_error():
    x, mean, std = _batch()
    lengths = torch.tensor([40, 30, 12])
    same = geometric_losses(x, x, lengths, mean, std)
    assert float(same["velocity"]) == 0.0
    noisy = geometric_losses(x + 0.1 * torch.randn_like(x), x, lengths, mean, std)
    noisier = geometric_losses(x + 0.3 * torch.randn_like(x), x, lengths, mean, std)
    assert 0.0 < float(noisy["velocity"]) < float(noisier["velocity"])


def test_foot_loss_is_the_foot_speed_on_contact_frames():
    x, mean, std = _batch(b=1, t=20)
    lengths = torch.tensor([20])
    joints = features_to_joints(x * std + mean)[0] * 100.0
    speed = ((joints[1:] - joints[:-1]) ** 2).sum(-1)[:, [7, 10, 8, 11]]
    contact = x[0, :-1, 259:263]
    want = float((speed * contact).sum() / contact.sum())
    assert abs(float(geometric_losses(x, x, lengths, mean, std)["foot"]) - want) < 1e-9 * max(1.0, want)


def test_padding_frames_do_not_count_and_gradients_flow():
    x, mean, std = _batch()
    lengths = torch.tensor([40, 30, 12])
    pred = x.clone()
    pred[1, 30:] += 5.0  # garbage past row 1's length
    pred[2, 12:] -= 3.0
    out = geometric_losses(pred, x, lengths, mean, std)
    assert float(out["velocity"]) == 0.0
    pred = (x + 0.1).requires_grad_(True)
    loss = geometric_losses(pred, x, lengths, mean, std)
    (loss["foot"] + loss["velocity"]).backward()
    assert pred.grad is not None and float(pred.grad.abs().sum()) > 0.0
    assert float(pred.grad[1, 31:].abs().sum()) == 0.0  # the frame after the last valid one has no say


def test_crops_never_include_frame_zero():
    frames = np.arange(50, dtype=np.float32)[:, None].repeat(263, 1)
    data = MotionTextDataset([(frames, ["a person waves"])], np.zeros(263), np.ones(263), max_frames=196, min_frames=10)
    rng = random.Random(0)
    for _ in range(20):
        _, x, length = data.sample(0, rng)
        assert x[0, 0] >= 1.0 and length == 49
