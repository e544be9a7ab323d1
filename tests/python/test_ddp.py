"""Distributed training: torchrun with 2 CPU processes (gloo) against 1 process, and resumes that
move a run between world sizes.

The trainer draws each step's global batch, crops, captions, timesteps, noise and condition
dropout from generators seeded by the step, and rank r trains micro-batches r, r+W, ... of the
same partition, so 1 and 2 processes compute the same step. The commands are the ones
docs/training.md gives ("Several processes"). Needs ../shared (a small real dataset build).
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from conftest import small_bandai_build

REPO = pathlib.Path(__file__).resolve().parents[2]
# Float32 sums in another order (two processes' gradients averaged by gloo): measured 7e-8 on
# weights of magnitude 1 after 3 steps and 1.2e-7 after the 6 steps with two moves on the bn-v3
# subset; 1.1e-6 after 3 steps on the bn-v4 subset (other windows), where the largest
# differences sit on weights of magnitude 1e-4 whose gradients are nearly zero: AdamW divides
# them by a nearly zero second moment, so the order of the sums moves the step itself (at most
# lr per step). The losses agree to the 5 decimals of the log.
WEIGHT_TOLERANCE = 3e-6


def test_trainer_options_cannot_be_taken_by_torchrun():
    from torch.distributed.run import get_args_parser

    from training.train import make_parser

    theirs = [o for o in get_args_parser()._option_string_actions if o.startswith("--")]
    ours = [o for o in make_parser()._option_string_actions if o.startswith("--") and o != "--help"]
    for option in ours:
        # argparse takes any unambiguous prefix: none of ours may start one of torchrun's options.
        clash = [t for t in theirs if t.startswith(option)]
        assert not clash, f"torchrun would read {option} as {clash}"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> pathlib.Path:
    work = tmp_path_factory.mktemp("ddp")
    root = small_bandai_build(work, clips=48, compositions=16, stops=8)
    cfg = json.loads((REPO / "training" / "configs" / "tiny.json").read_text())
    cfg["data"] = {"kind": "bandai", "root": str(root)}
    cfg["train"].update({"steps": 6, "batch_size": 8, "micro_batches": 4, "save_minutes": 100})
    (work / "tiny.json").write_text(json.dumps(cfg))
    return work


def _train(work: pathlib.Path, run: str, steps: int, procs: int) -> str:
    # --until-step keeps the learning-rate schedule of train.steps (6) whatever the sitting.
    args = ["--config", str(work / "tiny.json"), "--run-dir", str(work / run), "--until-step", str(steps),
            "--threads", "1"]  # fmt: skip
    if procs == 1:
        cmd = [sys.executable, "-m", "training.train", *args]
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={procs}",
               "-m", "training.train", *args]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r.stdout


def _ckpt(work: pathlib.Path, run: str) -> dict:
    import torch

    return torch.load(work / run / "ckpt.pt", map_location="cpu", weights_only=False)


def _losses(work: pathlib.Path, run: str) -> list:
    return [float(line.split("\t")[1]) for line in (work / run / "loss.log").read_text().splitlines()]


def _max_difference(a: dict, b: dict) -> float:
    return max(float((a[k] - b[k]).abs().max()) for k in a)


def test_two_processes_match_one_and_resume_across_world_sizes(workdir):
    # One process, 6 steps in two sittings (3 + 3); two processes for the first 3 steps.
    _train(workdir, "one", 3, 1)
    one_at_3 = _ckpt(workdir, "one")
    out = _train(workdir, "two", 3, 2)
    assert "weights agree across 2 ranks: max checksum difference 0" in out
    two = _ckpt(workdir, "two")
    assert two["step"] == 3 and two["world"] == 2
    assert _max_difference(one_at_3["model"], two["model"]) < WEIGHT_TOLERANCE
    _train(workdir, "one", 6, 1)
    # Then 2 -> 1 process for one step, and 1 -> 2 processes for the last two.
    _train(workdir, "two", 4, 1)
    assert _ckpt(workdir, "two")["world"] == 1
    out = _train(workdir, "two", 6, 2)
    assert "resumed" in out and "weights agree across 2 ranks" in out

    one, moved = _ckpt(workdir, "one"), _ckpt(workdir, "two")
    assert one["step"] == moved["step"] == 6
    assert _max_difference(one["model"], moved["model"]) < WEIGHT_TOLERANCE
    assert _max_difference(one["ema"], moved["ema"]) < WEIGHT_TOLERANCE
    np.testing.assert_allclose(_losses(workdir, "one"), _losses(workdir, "two"), rtol=0, atol=2e-5)
    assert len(_losses(workdir, "two")) == 6  # rank 0 alone logs: one line per step


def test_two_nodes_on_localhost_rendezvous_and_match(workdir):
    """The multi-node command of docs/training.md, with two single-process "nodes" on this machine."""
    import socket

    with socket.socket() as sock:  # a free port for the c10d rendezvous
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes=2", "--nproc_per_node=1",
           "--rdzv-backend=c10d", f"--rdzv-endpoint=localhost:{port}", "--rdzv-id=test-two-nodes",
           "-m", "training.train", "--config", str(workdir / "tiny.json"), "--run-dir", str(workdir / "nodes"),
           "--until-step", "2", "--threads", "1"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    nodes = [subprocess.Popen(cmd, cwd=workdir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for _ in range(2)]  # fmt: skip
    outputs = [p.communicate(timeout=1800)[0] for p in nodes]
    assert all(p.returncode == 0 for p in nodes), "\n".join(o[-2000:] for o in outputs)
    assert any("weights agree across 2 ranks: max checksum difference 0" in o for o in outputs)
    _train(workdir, "nodes-one", 2, 1)
    assert _max_difference(_ckpt(workdir, "nodes")["model"], _ckpt(workdir, "nodes-one")["model"]) < WEIGHT_TOLERANCE
