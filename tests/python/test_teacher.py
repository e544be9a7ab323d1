"""The teacher term of a fine-tune (train.teacher, training/trainer.py's Teacher): samples of the
groups a model already does well regress onto that model's own prediction, so a fine-tune that
teaches rare actions keeps the common ones (and the edits made on them).

The unit tests need no data: a tiny random model exported with one set of feature statistics is
asked about a clip normalised with another, and its answer must be the one it gives in raw
units. The run test trains two steps on a small real build (needs ../shared).
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import randomize, small_bandai_build

from training import edit_distill
from training.model import diffusion
from training.model.io import export_model
from training.model.motionclr import MotionCLR, MotionCLRConfig
from training.trainer import Teacher

REPO = pathlib.Path(__file__).resolve().parents[2]
TINY = {"base_dim": 16, "dim_mults": [1, 1], "time_dim": 16, "text_latent_dim": 16, "text_ff": 32, "text_layers": 1,
        "text_dim": 384, "max_tokens": 8}  # fmt: skip


def _tiny_file(tmp_path, mean, std):
    torch.manual_seed(0)
    # randomize(): a fresh model's zero-initialised output layers would answer 0 to everything.
    model = randomize(MotionCLR(MotionCLRConfig.from_dict(TINY))).eval()
    path = tmp_path / "teacher.safetensors"
    export_model(model, path, mean, std, "f32")
    return model, path


def _stats(seed):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1, 263).astype(np.float32), rng.uniform(0.2, 2.0, 263).astype(np.float32)


def test_the_teacher_answers_in_the_students_normalisation(tmp_path):
    t_mean, t_std = _stats(1)
    s_mean, s_std = _stats(2)  # a newer dataset: other statistics
    model, path = _tiny_file(tmp_path, t_mean, t_std)
    groups = ["walk", "kick", "walk"]
    teacher = Teacher(path, ["walk"], groups, s_mean, s_std, "cpu")
    assert teacher.rows([0, 1, 2, 1]) == [0, 2]

    gen = torch.Generator().manual_seed(3)
    raw = torch.randn(2, 16, 263, generator=gen) * 0.5  # a clip in raw feature units
    noise = torch.randn(raw.shape, generator=gen)
    t = torch.tensor([10, 700])
    tokens = torch.randn(2, 8, 384, generator=gen)
    lengths = torch.tensor([16, 16])
    cond_indices = torch.tensor([0])  # row 1 unconditioned, as condition dropout does
    acp = diffusion.alphas_cumprod()

    x0_student = (raw - torch.from_numpy(s_mean)) / torch.from_numpy(s_std)
    got = teacher.predict(x0_student, noise, t, tokens, lengths, cond_indices, acp)
    got_raw = got * torch.from_numpy(s_std) + torch.from_numpy(s_mean)

    # The same question asked of the model directly, in its own normalisation.
    x0_teacher = (raw - torch.from_numpy(t_mean)) / torch.from_numpy(t_std)
    with torch.no_grad():
        xt = diffusion.add_noise(x0_teacher, noise, t, acp)
        out = model.forward_unet(xt, t, model.encode_text(tokens), cond_indices)
    want_raw = out * torch.from_numpy(t_std) + torch.from_numpy(t_mean)
    err = float(((got_raw - want_raw) ** 2).sum() / (want_raw**2).sum())
    assert err < 1e-6, f"normalised error {err:.3g}"


def test_unknown_teacher_groups_are_named(tmp_path):
    mean, std = _stats(1)
    _, path = _tiny_file(tmp_path, mean, std)
    with pytest.raises(ValueError, match=r"\['kcik'\] are not groups of the data"):
        Teacher(path, ["walk", "kcik"], ["walk", "kick"], mean, std, "cpu")


def test_posture_groups_are_their_own_rows_and_checked(tmp_path):
    from training.losses import UPPER_BODY_FEATURES

    mean, std = _stats(1)
    _, path = _tiny_file(tmp_path, mean, std)
    teacher = Teacher(path, ["walk"], ["walk", "stand", "kick"], mean, std, "cpu", pose_groups=["stand"])
    assert teacher.rows([0, 1, 2]) == [0] and teacher.pose_rows([1, 0, 1, 2]) == [0, 2]
    with pytest.raises(ValueError, match=r"train.teacher_pose_groups \['sit'\] are not groups"):
        Teacher(path, ["walk"], ["walk", "stand"], mean, std, "cpu", pose_groups=["sit"])
    with pytest.raises(ValueError, match=r"\['walk'\] are in both"):
        Teacher(path, ["walk"], ["walk", "stand"], mean, std, "cpu", pose_groups=["walk"])
    # 13 joints, 3 positions and 6 rotation values each; no root channel, velocity or foot contact.
    assert len(set(UPPER_BODY_FEATURES)) == 13 * 9
    assert min(UPPER_BODY_FEATURES) >= 4 and max(UPPER_BODY_FEATURES) < 193


@pytest.fixture(scope="module")
def small_build(tmp_path_factory) -> pathlib.Path:
    return small_bandai_build(tmp_path_factory.mktemp("teacher"), clips=24, compositions=8, stops=4)


def _run(work, root, name, train_extra, init=None):
    cfg = json.loads((REPO / "training" / "configs" / "tiny.json").read_text())
    cfg["data"] = {"kind": "bandai", "root": str(root)}
    cfg["train"].update({"steps": 2, "batch_size": 8, "micro_batches": 2, "save_minutes": 100} | train_extra)
    (work / f"{name}.json").write_text(json.dumps(cfg))
    cmd = [sys.executable, "-m", "training.train", "--config", str(work / f"{name}.json"), "--run-dir",
           str(work / name), "--threads", "1", "--export", str(work / f"{name}.safetensors")]  # fmt: skip
    if init:
        cmd += ["--init-from", str(init), "--restart-schedule"]
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    losses = [float(line.split("\t")[1]) for line in (work / name / "loss.log").read_text().splitlines()]
    return r.stdout, losses


def test_a_student_equal_to_its_teacher_adds_nothing_then_differs(small_build, tmp_path):
    # A base model, then two fine-tunes from it: one with the base as teacher on every group.
    # On the first step the student is the teacher (same weights, same rows unconditioned), so
    # the teacher term is zero and the loss is the plain one; after one optimiser step it is not.
    _run(tmp_path, small_build, "base", {})
    base = tmp_path / "base.safetensors"
    from training.data.datasets import BandaiDataset

    groups = sorted(set(BandaiDataset(small_build, "train", 64).groups))
    _, plain = _run(tmp_path, small_build, "plain", {}, init=base)
    out, taught = _run(tmp_path, small_build, "taught",
                       {"teacher": str(base), "teacher_loss": 1.0, "teacher_groups": groups}, init=base)  # fmt: skip
    assert f"teacher {base} (weight 1.0) on " in out
    assert taught[0] == pytest.approx(plain[0], abs=2e-5)
    assert taught[1] != pytest.approx(plain[1], abs=1e-6)
    # The posture-only term behaves alike: nothing while the student is the teacher, then a term.
    out, posed = _run(tmp_path, small_build, "posed", {"teacher": str(base), "teacher_loss": 1.0,
                      "teacher_groups": groups[:1], "teacher_pose_groups": groups[1:]}, init=base)  # fmt: skip
    assert "teacher's upper-body posture on " in out
    assert posed[0] == pytest.approx(plain[0], abs=2e-5)
    assert posed[1] != pytest.approx(plain[1], abs=1e-6)
    # A second teacher (here the base again) on the other groups: the same, on its own rows.
    out, second = _run(tmp_path, small_build, "second", {"teacher": str(base), "teacher_loss": 1.0,
                       "teacher_groups": groups[:1], "second_teacher": str(base),
                       "second_teacher_groups": groups[1:]}, init=base)  # fmt: skip
    assert f"second teacher {base} (weight 1.0) on " in out
    assert second[0] == pytest.approx(plain[0], abs=2e-5)
    assert second[1] != pytest.approx(plain[1], abs=1e-6)


def test_an_edit_hook_changes_only_its_span_and_window():
    erase = edit_distill.RowEdit("erase", 2, 4, 0.1, -0.05, (0.5, 1.0), True)
    ground = edit_distill.RowEdit("ground", 1, 2, 0.0, 0.0, (0.25, 0.75), False)
    same = edit_distill.RowEdit("emphasize", 3, 5, 1.0, 0.0, (0.0, 1.0), True)  # scale 1, weight 0: no change
    hook = edit_distill.make_hook([erase, ground, same], tokens=6)
    probs = torch.rand(3, 2, 8, 6).softmax(-1)  # rows, heads, 8 frames, 6 tokens
    assert hook("self", 0, probs, torch.arange(3)) is None
    out = hook("cross", 0, probs, torch.arange(3))
    changed = (out - probs).abs() > 0
    # erase: columns 2-3 in frames 4-7 only, p * 0.1 - 0.05
    assert changed[0, :, 4:, 2:4].all() and not changed[0, :, :4].any() and not changed[0, :, :, [0, 1, 4, 5]].any()
    torch.testing.assert_close(out[0, :, 4:, 2:4], probs[0, :, 4:, 2:4] * 0.1 - 0.05)
    # ground: column 1 zero outside frames 2-5, untouched inside
    assert (out[1, :, [0, 1, 6, 7], 1] == 0).all() and not changed[1, :, 2:6].any()
    assert not changed[2].any()
    # A layer that got only some rows (the engine's conditioned rows) edits those rows' own way.
    out_sub = hook("cross", 0, probs[[2, 0]], torch.tensor([2, 0]))
    torch.testing.assert_close(out_sub, out[[2, 0]])
    # Isolating edits hide their span from the other tokens; emphasis hides nothing.
    assert edit_distill.hidden([erase, ground, same]) == {0: [2, 3], 1: [1]}


def test_edited_rows_agree_when_the_student_is_the_teacher(tmp_path):
    # Teacher and student the same weights and statistics: the edited answers are equal (the
    # term is zero at the start of a fine-tune from the teacher) and differ from the unedited.
    import random

    from training.model.text_encoders import MiniLMEncoder
    from training.trainer import edited_rows_loss

    mean, std = _stats(1)
    model, path = _tiny_file(tmp_path, mean, std)
    teacher = Teacher(path, ["walk"], ["walk"] * 4, mean, std, "cpu")
    encoder = MiniLMEncoder(max_tokens=8)
    caps = ["a person walks forward", "somebody waves", "the figure raises both hands", "a man runs"]
    gen = torch.Generator().manual_seed(5)
    lengths = torch.tensor([16, 12, 16, 9])
    x0 = torch.randn(4, 16, 263, generator=gen)
    x0 *= (torch.arange(16)[None] < lengths[:, None]).float()[..., None]  # zero padding, as collate() pads
    noise = torch.randn(x0.shape, generator=gen)
    t = torch.tensor([5, 300, 600, 900])
    acp = diffusion.alphas_cumprod()
    xt = diffusion.add_noise(x0, noise, t, acp)
    loss = edited_rows_loss(model, teacher, encoder, random.Random(0), [0, 1, 2, 3], 4, caps, x0, noise, xt, t,
                            lengths, acp)  # fmt: skip
    assert float(loss.detach()) < 1e-10
    tokens, _ = encoder.encode(caps)
    every = torch.arange(4)
    plain = teacher.predict(x0, noise, t, tokens, lengths, every, acp)
    rng = random.Random(0)
    rows = rng.sample([0, 1, 2, 3], 4)
    edits = [edit_distill.draw(encoder, caps[k], rng) for k in rows]
    hidden = edit_distill.hidden(edits)
    edited_tokens, _ = encoder.encode([caps[k] for k in rows], hidden=hidden)
    edited = teacher.predict(x0[rows], noise[rows], t[rows], edited_tokens, lengths[rows], every, acp, hidden,
                             edit_distill.make_hook(edits, edited_tokens.shape[1]))  # fmt: skip
    assert float((edited - plain[rows]).abs().max()) > 1e-4
