"""`training.train --fork-from CKPT` (training/trainer.py): a new run continues another run's
checkpoint under its own config's schedule. It must carry the weights, the EMA and Adam's moments
(so the new recipe does not restart the optimiser cold), and run its own lr from its own step 0
(which a plain resume cannot: the checkpoint's scheduler state brings the old lr back).

Trains a tiny model for two steps on a small real build (needs ../shared), then forks it.
"""

import json
import os
import pathlib
import subprocess
import sys

import pytest
import torch
from conftest import small_bandai_build

REPO = pathlib.Path(__file__).resolve().parents[2]


def _train(work, root, name, lr, extra=()):
    cfg = json.loads((REPO / "training" / "configs" / "tiny.json").read_text())
    cfg["data"] = {"kind": "bandai", "root": str(root)}
    cfg["train"].update({"steps": 2, "batch_size": 4, "lr": lr, "warmup": 1})
    (work / f"{name}.json").write_text(json.dumps(cfg))
    cmd = [sys.executable, "-m", "training.train", "--config", str(work / f"{name}.json"), "--run-dir",
           str(work / name), "--threads", "1", *extra]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r.stdout, torch.load(work / name / "ckpt.pt", map_location="cpu", weights_only=False)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    work = tmp_path_factory.mktemp("fork")
    root = small_bandai_build(work, clips=12, compositions=4, stops=2)
    _, first = _train(work, root, "first", 1e-4)
    out, forked = _train(work, root, "forked", 5e-3, ["--fork-from", str(work / "first" / "ckpt.pt")])
    return first, out, forked


def test_the_fork_runs_its_own_schedule_from_step_0(runs):
    first, out, forked = runs
    assert "forked " in out and "(its step 2) into a new schedule at step 0" in out
    assert forked["step"] == 2  # its own two steps, not 2 + 2
    assert forked["sched"]["base_lrs"] == [pytest.approx(5e-3)]
    assert all(g["initial_lr"] == pytest.approx(5e-3) for g in forked["opt"]["param_groups"])
    assert first["sched"]["base_lrs"] == [pytest.approx(1e-4)]


def test_the_fork_carries_weights_ema_and_adam_moments(runs):
    first, _, forked = runs
    # Adam's per-parameter step count goes on from the first run's: its moments came along.
    steps_first = {int(s["step"]) for s in first["opt"]["state"].values()}
    steps_forked = {int(s["step"]) for s in forked["opt"]["state"].values()}
    assert steps_first == {2} and steps_forked == {4}
    # The weights moved on from the first run's (two more steps at a far larger lr) ...
    moved = [
        n for n, v in forked["model"].items() if v.dtype.is_floating_point and not torch.equal(v, first["model"][n])
    ]
    assert moved
    # ... and the EMA started from the first run's EMA: at decay 0.998 over two steps it stays far
    # closer to that EMA than to the forked run's raw weights.
    name = moved[0]
    ema_gap = (forked["ema"][name] - first["ema"][name]).norm()
    raw_gap = (forked["model"][name] - first["ema"][name]).norm()
    assert ema_gap < raw_gap
