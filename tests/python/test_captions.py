"""Caption set bn-v2 (training/data/captions.py), the measured facts it states
(training/data/describe.py) and the group-balanced sampling of the trainer."""

import random
import re

import numpy as np
import pytest

from training.data import captions as cap
from training.data import describe, skeleton
from training.data.datasets import MotionTextDataset


def test_every_phrase_has_an_ing_form():
    for content, phrases in cap.CONTENT_PHRASES.items():
        for p in phrases:
            ing = cap.ing_form(p.replace("{side}", "left"))
            assert ing.split()[0].endswith("ing"), (content, p, ing)
    assert cap.ing_form("raises both arms and lowers them again") == "raising both arms and lowering them again"
    assert cap.ing_form("walks, then stands still") == "walking, then stands still"


def test_captions_are_deterministic_distinct_and_varied():
    a = cap.clip_captions("walk-back", "normal", random.Random(5), count=12)
    b = cap.clip_captions("walk-back", "normal", random.Random(5), count=12)
    assert a == b and len(set(a)) == len(a) == 12
    # Several sentence forms: full sentences, "is -ing", fragments without a full stop.
    assert any(c.endswith(".") for c in a) and any(not c.endswith(".") for c in a)
    assert any(re.search(r"\b\w+ing\b", c) for c in a)


def test_side_phrases_follow_the_measured_side():
    rng = random.Random(0)
    with_side = cap.clip_captions("kick", "normal", rng, count=40, facts={"side": "left"})
    assert any("left" in c for c in with_side) and not any("right" in c for c in with_side)
    assert not any("{side}" in c for c in with_side)
    without = cap.clip_captions("kick", "normal", rng, count=20)
    assert not any("left" in c or "right" in c for c in without)


def test_stop_captions_state_the_counted_steps():
    caps = cap.stop_captions("walk", 4, "normal", random.Random(2), count=12)
    assert len(set(caps)) == len(caps) > 6
    assert any("four" in c or " 4 " in c for c in caps)
    assert all(re.search(r"stop|stands still|standing still", c) for c in caps)
    starts = cap.stop_captions("run", 6, "normal", random.Random(2), count=6, starts=True)
    assert all(re.search(r"stand|wait", c.lower()) for c in starts)


def _kick_joints(left: bool) -> np.ndarray:
    """A standing body (HumanML3D rest offsets) that lifts one foot 0.5 m in the middle."""
    pose = np.zeros((22, 3))
    for j, p in enumerate(skeleton.PARENTS):
        parent = pose[p] if p >= 0 else np.array([0.0, 0.95, 0.0])
        pose[j] = parent + skeleton.RAW_OFFSETS[j] * skeleton.TARGET_BONE_LENGTHS[j]
    joints = np.repeat(pose[None], 40, axis=0)
    lift = 0.5 * np.sin(np.linspace(0, np.pi, 40))
    for j in (4, 7, 10) if left else (5, 8, 11):
        joints[:, j, 1] += lift * (1.0 if j != 4 and j != 5 else 0.5)
    return joints


def test_kicking_side_is_measured_and_swaps_on_the_mirror():
    left = _kick_joints(left=True)
    assert describe.describe(left, "kick")["side"] == "left"
    assert describe.describe(skeleton.mirror_joints(left), "kick")["side"] == "right"
    assert describe.describe(_kick_joints(left=False), "kick")["side"] == "right"


def test_group_balanced_sampling_weights():
    motions = [(np.zeros((50, 263), np.float32), ["x"])] * 110
    data = MotionTextDataset(motions, np.zeros(263), np.ones(263), 196)
    data.groups = ["walk"] * 100 + ["kick"] * 4 + ["composition"] * 6
    w = data.sampling_weights({"power": 0.25, "fixed": {"composition": 0.2}})
    assert abs(sum(w) - 1.0) < 1e-9
    share = data.group_shares
    assert abs(share["composition"] - 0.2) < 1e-12
    # Share proportional to size ** 0.25: the 4 kicks get (4/100)**0.25 = 0.45 of the walks' share,
    # about 7 times their uniform share (0.247 against 4/110).
    assert abs(share["kick"] / share["walk"] - (4 / 100) ** 0.25) < 1e-9
    assert share["kick"] > 5 * 4 / 110
    assert data.sampling_weights(None) is None
    with pytest.raises(ValueError, match="unknown data.balance keys"):
        data.sampling_weights({"powr": 0.5})


def test_captions_fit_the_text_encoder():
    from training.data.build_dataset import word_piece_counter

    count = word_piece_counter()
    if count is None:
        pytest.skip("transformers' MiniLM tokenizer is not installed")
    cap.set_length_check(count)
    try:
        rng = random.Random(0)
        long_ones = ["raise-up-left-hand", "raise-up-right-hand", "raise-up-both-hands"]
        for _ in range(30):
            for c in cap.composition_captions(long_ones, "not-confident", rng, count=4):
                assert count(c) <= cap.MAX_PIECES, c
    finally:
        cap.set_length_check(None)
    # Without a tokenizer the bound is in words and punctuation (22 for 30 pieces).
    assert cap.fits("a person walks forward")
    assert not cap.fits(" ".join(["walks"] * 23))


def test_standing_clips_teach_that_a_bare_subject_means_standing():
    # The edits leave about "a person" where they hide a phrase; bn-v5 captions standing clips
    # with a bare subject so that reads as standing still (captions.bare_subject_captions).
    a = cap.bare_subject_captions("take_s3")
    assert a == cap.bare_subject_captions("take_s3") and len(set(a)) == len(a) == 4
    assert all(cap.is_bare_subject(c) for c in a)
    assert not cap.is_bare_subject("a person stands still") and not cap.is_bare_subject("somebody kicks")
    # Drawn from their own generator: the clip captions that follow are not changed by them.
    rng = random.Random(7)
    before = cap.clip_captions("walk", "normal", rng, count=6)
    cap.bare_subject_captions("another_clip")
    assert cap.clip_captions("walk", "normal", rng, count=6) != before  # the stream moved on ...
    assert cap.clip_captions("walk", "normal", random.Random(7), count=6) == before  # ... by itself only


def test_every_action_clip_has_its_plainest_sentence():
    # bn-v6: the sentence most people type first ("a person raises both hands") was rare among the
    # styled paraphrases; each clip now carries it (captions.plain_captions), from its own generator.
    a = cap.plain_captions("raise-up-both-hands", "take_w0001")
    assert a[0] == "A person raises both hands."
    assert a == cap.plain_captions("raise-up-both-hands", "take_w0001") and len(set(a)) == len(a) == 3
    assert all(c.lower().startswith("a person ") for c in a)
    # The measured side fills side phrases; without one they are left out, never printed as "{side}".
    kicks = {c for k in range(40) for c in cap.plain_captions("kick", f"k{k}", {"side": "left"})}
    assert any("left" in c for c in kicks) and not any("{side}" in c or "right" in c for c in kicks)
    assert not any("{side}" in c for k in range(40) for c in cap.plain_captions("kick", f"k{k}"))
    assert cap.plain_captions("bow", "b1")[0] == "A person bows."
