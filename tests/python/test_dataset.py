"""Dataset pipeline: the 263-d features against the HumanML3D golden samples, a deterministic build
of a small subset of the Bandai-Namco archive, and a two-step training run on that build.

Everything here reads ../shared (the golden samples, the archive) and skips when it is absent.
"""

import filecmp
import json
import pathlib

import numpy as np
import pytest

from training.data import skeleton

REPO = pathlib.Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "data"
GOLDEN = SHARED / "humanml3d"
ARCHIVE = SHARED / "bandai-namco" / "bandai-namco-train.tar.xz"
SAMPLES = ["000000", "012314"]
SUBSET_CLIPS = 32  # dataset 1's bow and bye takes (15 styles each) and two more: compositions happen


def _need(path: pathlib.Path) -> None:
    if not path.exists():
        pytest.skip(f"{path} is absent: these tests need ../shared next to the repository")


@pytest.mark.parametrize("name", SAMPLES)
def test_features_to_joints_matches_golden(name):
    _need(GOLDEN)
    vecs = np.load(GOLDEN / "new_joint_vecs" / f"{name}.npy")
    joints = np.load(GOLDEN / "new_joints" / f"{name}.npy")
    assert np.abs(skeleton.features_to_joints(vecs) - joints).max() < 1e-5


@pytest.mark.parametrize("name", SAMPLES)
def test_joints_to_features_matches_golden(name):
    _need(GOLDEN)
    vecs = np.load(GOLDEN / "new_joint_vecs" / f"{name}.npy")
    joints = np.load(GOLDEN / "new_joints" / f"{name}.npy")
    feats = skeleton.joints_to_features(joints)
    assert feats.shape == vecs[:-1].shape
    # The facing direction is smoothed with a sigma-20 Gaussian over the whole clip; the golden
    # vectors were made from one frame more, which shifts the filter's edge over the last 80 frames.
    assert np.abs(feats[:-80] - vecs[:-1][:-80]).max() < 1e-4


@pytest.fixture(scope="module")
def subset(tmp_path_factory) -> pathlib.Path:
    _need(ARCHIVE)
    from training.eval.clips import extract_sample

    return extract_sample(ARCHIVE, tmp_path_factory.mktemp("bn-subset"), SUBSET_CLIPS)


@pytest.fixture(scope="module")
def built(subset, tmp_path_factory) -> pathlib.Path:
    from training.data.build_dataset import build

    return build(subset, tmp_path_factory.mktemp("built-a"), n_compositions=24, seed=3)


def test_build_is_deterministic(subset, built, tmp_path):
    from training.data.build_dataset import build

    again = build(subset, tmp_path, n_compositions=24, seed=3)
    assert again.name == built.name  # same inputs, same cache key
    for name in ("features.npy", "index.json", "mean.npy", "std.npy"):
        assert filecmp.cmp(built / name, again / name, shallow=False), f"{name} differs between two builds"
    items = json.loads((built / "index.json").read_text())["items"]
    assert any(it["id"].startswith("comp") for it in items), "the subset should produce compositions"
    assert {it["split"] for it in items} == {"train", "val"}
    feats = np.load(built / "features.npy")
    assert feats.shape == (sum(it["length"] for it in items), 263) and np.isfinite(feats).all()


def test_two_step_training_run(built, tmp_path, monkeypatch):
    """python -m training.train --config training/configs/tiny.json --max-steps 2, on the subset build.

    The config is tiny.json with data.root pointing at the subset (the default cache would mean
    building the whole dataset); run from tmp_path so the caption-feature cache lands there too.
    One thread: on a busy machine two OpenMP threads can make these tiny steps 30 times slower.
    """
    torch = pytest.importorskip("torch")
    from training import train

    cfg = json.loads((REPO / "training" / "configs" / "tiny.json").read_text())
    cfg["data"] = {"kind": "bandai", "root": str(built)}
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps(cfg))
    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()
    run = tmp_path / "run"
    try:
        assert train.main(["--config", str(config), "--run-dir", str(run), "--max-steps", "2", "--threads", "1"]) == 0
    finally:
        torch.set_num_threads(threads)  # training.train sets the process-wide count; restore it
    ckpt = torch.load(run / "ckpt.pt", map_location="cpu", weights_only=False)
    assert ckpt["step"] == 2
    losses = [float(line.split("\t")[1]) for line in (run / "loss.log").read_text().splitlines()]
    assert len(losses) == 2 and all(np.isfinite(losses))
