"""The prepared GPU run (training/gpu_run.py) end to end on the CPU: pack a small sample of the
motion capture, rebuild the dataset from the pack as the GPU machine would, train the tiny config
for a few steps in one process and in two (torchrun, gloo), read the report and load the exported
model. Needs ../shared (a sample of the Bandai-Namco archive) and the MiniLM pip package."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
ARCHIVE = REPO.parent / "shared" / "data" / "bandai-namco" / "bandai-namco-train.tar.xz"


@pytest.fixture(scope="module")
def packed(tmp_path_factory) -> tuple[pathlib.Path, pathlib.Path]:
    if not ARCHIVE.exists():
        pytest.skip(f"{ARCHIVE} is absent: this test needs ../shared next to the repository")
    from training.eval.clips import extract_sample

    work = tmp_path_factory.mktemp("gpu")
    source = extract_sample(ARCHIVE, work / "bn", 24)
    out = work / "pack.npz"
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-m", "training.gpu_run", "pack", "--source", str(source), "--out", str(out),
                        "--work", str(work / "extract")], cwd=work, env=env, capture_output=True, text=True,
                       timeout=900)  # fmt: skip
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return source, out


def test_pack_rebuilds_the_same_dataset(packed, tmp_path):
    """The build from the pack has the motions and captions of the build from the BVH files, and
    features equal to the 0.1 mm rounding of the joints."""
    from training.data.build_dataset import build

    source, pack = packed
    assert pack.stat().st_size < 16 * 2**20  # the whole archive's pack is measured in docs/training.md
    a = build(source, tmp_path / "bvh", n_compositions=8, seed=3, n_stops=4)
    b = build(pack, tmp_path / "pack", n_compositions=8, seed=3, n_stops=4)
    assert a.name != b.name  # a packed build never reuses (or poisons) a BVH build's cache
    ia, ib = (json.loads((p / "index.json").read_text())["items"] for p in (a, b))
    assert [(i["id"], i["length"], i["captions"]) for i in ia] == [(i["id"], i["length"], i["captions"]) for i in ib]
    fa, fb = np.load(a / "features.npy"), np.load(b / "features.npy")
    # In the trainer's units (divided by the BVH build's std): measured on this sample, at most
    # 0.25 and 0.006 on average. The root's yaw rate is the most sensitive (a 1 mm rounding moved
    # it by 19). Foot contacts (0/1) may flip on a frame whose speed sits at the threshold.
    moved = np.abs(fa[:, :259] - fb[:, :259]) / np.load(a / "std.npy")[:259]
    print(f"normalised feature change: max {moved.max():.3g}, mean {moved.mean():.3g}")
    assert moved.max() < 0.5 and moved.mean() < 0.05
    assert np.mean(fa[:, 259:] != fb[:, 259:]) < 1e-3


def test_packed_text_encoder_is_close_to_the_full_one(packed, tmp_path):
    import random

    import torch

    from training.data.captions import clip_captions
    from training.data.pack import unpack_encoder
    from training.model.text_encoders import MiniLMEncoder

    rng = random.Random(0)
    texts = [t for c in ("walk", "kick", "raise-up-left-hand", "bow") for t in clip_captions(c, "happy", rng, count=8)]
    full = MiniLMEncoder()
    small = MiniLMEncoder(model_dir=unpack_encoder(packed[1], tmp_path / "minilm"))
    a, mask = full.encode(texts)
    b, _ = small.encode(texts)
    cos = torch.nn.functional.cosine_similarity(a, b, dim=-1)[mask]
    print(f"packed encoder: token cosine min {cos.min():.4f}, mean {cos.mean():.5f}")
    assert cos.min() > 0.99 and cos.mean() > 0.999


def _run(packed, work: pathlib.Path, procs: int) -> dict:
    _, pack = packed
    cmd = [sys.executable, "-m", "training.gpu_run", "run", "--pack", str(pack), "--work", str(work),
           "--config", str(REPO / "training" / "configs" / "tiny.json"), "--steps", "3", "--batch-size", "4",
           "--procs", str(procs), "--threads", "1", "--compositions", "8", "--stops", "4", "--out", str(work / "out")]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, cwd=work.parent, env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    report = json.loads((work / "out" / "report.json").read_text())
    assert report["processes"] == procs and report["steps"] == 3 and report["global_batch"] == 4
    assert report["device"] == "cpu" and report["step_seconds_median"] > 0 and report["samples_per_second"] > 0
    assert len(report["peak_memory_mib"]) == procs and min(report["peak_memory_mib"]) > 0
    return report


def test_run_one_process_then_two_with_gloo(packed, tmp_path):
    from training.model.io import load_exported

    one = _run(packed, tmp_path / "one", 1)
    model, _, _, meta = load_exported(pathlib.Path(one["model"]))
    assert meta["train_steps"] == "3" and model.cfg.base_dim == 32
    two = _run(packed, tmp_path / "two", 2)
    assert pathlib.Path(two["model"]).is_file()
    # The same global batch and data order on 2 processes: the same weights up to float32 sums
    # in another order. Almost every weight agrees to 1e-6. The exceptions are weights whose
    # gradient is nearly zero (zero-initialised convolutions): AdamW's first steps move them by
    # about lr * sign(gradient), so a sum in another order can flip a step (measured: 2.1e-5 on
    # weights of magnitude 1.2e-4 after 3 steps at lr 1e-4, on an AMD EPYC), never more than
    # 2 lr per step (test_ddp.py states the same for the trainer).
    import torch

    a, b = (torch.load(tmp_path / n / "run" / "ckpt.pt", weights_only=False)["model"] for n in ("one", "two"))
    diff = torch.cat([(a[k] - b[k]).abs().flatten() for k in a])
    lr, steps = json.loads((REPO / "training" / "configs" / "tiny.json").read_text())["train"]["lr"], 3
    assert float((diff > 1e-6).float().mean()) < 1e-3, f"{int((diff > 1e-6).sum())} of {diff.numel()} weights differ"
    assert float(diff.max()) <= 2 * lr * steps


def test_worker_options_cannot_be_taken_by_torchrun():
    from torch.distributed.run import get_args_parser

    from training.gpu_run import make_parser

    theirs = [o for o in get_args_parser()._option_string_actions if o.startswith("--")]
    worker = make_parser()._subparsers._group_actions[0].choices["worker"]
    for option in (o for o in worker._option_string_actions if o.startswith("--") and o != "--help"):
        assert not [t for t in theirs if t.startswith(option)], option
