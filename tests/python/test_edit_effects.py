"""Visible effects of the attention edits on the trained default model (not a random one).

Measured by training/eval/edit_effects.py, which docs/editing.md's "Measured effects" table
comes from. Only the effects that the current default model shows reliably over several prompts
and seeds are asserted here, each with its margin; the others are reported in docs/editing.md
until the model is strong enough for them (the editing issue stays open for those).
"""

import os
import pathlib

import numpy as np
import pytest

from training.eval import edit_effects

REPO = pathlib.Path(__file__).resolve().parents[2]
# MOTIONCLR_EFFECTS_MODEL checks a candidate before it replaces the default model.
MODEL = pathlib.Path(os.environ.get("MOTIONCLR_EFFECTS_MODEL", REPO / "models" / "motionclr-default.safetensors"))
EVALUATOR = REPO / "models" / "evaluator.safetensors"


@pytest.fixture(scope="module")
def effects(motionclr_module):
    if not MODEL.is_file() or not EVALUATOR.is_file():
        pytest.skip("the default model or the evaluator is not in this checkout (models/)")
    from training.eval.model import load_evaluator

    evaluator, _ = load_evaluator(EVALUATOR)
    return edit_effects.EditEffects(motionclr_module.Engine(str(MODEL)), evaluator, seeds=(1, 2, 3))


def test_replacement_changes_the_action_to_the_new_words(effects):
    # The edited motion must sit closer to the new prompt than to the reference prompt in the
    # evaluator's joint text-motion space, for every seed.
    for reference, edited, word, group in edit_effects.REPLACE_CASES[:2]:
        r = effects.replace(reference, edited, word, group)
        print(edited, "margins", np.round(r["distance_margin"], 3), "active IoU", np.round(r["active_iou"], 2))
        assert all(r["retrieves_new_words"]), r
        assert min(r["distance_margin"]) > 0.05, r
        if edited == "a person runs forward":
            # In place: the running legs are active where the walking legs were (paper: IoU >= 0.6).
            assert np.mean(r["active_iou"]) >= 0.6, r


def test_emphasis_energy_rises_with_the_weight_for_raising_hands(effects):
    prompt, word, group = edit_effects.EMPHASIS_CASES[1]  # "a person raises both hands"
    r = effects.emphasis(prompt, word, group)
    print(prompt, "arm energy x1e4 per weight", np.round(np.array(r["energy"]) * 1e4, 2))
    assert r["monotonic"] == 1.0, r  # strictly increasing over -0.5, -0.25, 0, 0.25, 0.5 for every seed
    assert r["ratio_max_min"] > 2.0, r


def test_erasing_weakens_the_kick_inside_the_window(effects):
    prompt, word, group = edit_effects.ERASE_CASES[0]  # "a person kicks", second half erased
    r = effects.erase(prompt, word, group)  # anchored to the unedited take, as the add-on runs it
    print(prompt, "leg energy inside / baseline", np.round(r["energy_ratio_inside"], 2),
          "joint change before the window (m)", np.round(r["mean_joint_change_outside_m"], 3))  # fmt: skip
    assert max(r["energy_ratio_inside"]) < 0.75, r
    # The rest stays the take: under 3 cm per joint on average before the window (its 6-frame
    # feather included), where an unanchored erase moves it 12-27 cm.
    assert max(r["mean_joint_change_outside_m"]) < 0.03, r


def test_variations_differ_from_each_other_yet_stay_close_to_their_example(effects):
    for prompt in edit_effects.VARIATION_CASES:
        r = effects.variations(prompt, count=4)
        print(prompt, "pairwise m", np.round(r["pairwise_joint_distance_m"], 3),
              "closer", r["share_closer_to_example_than_other_prompts"])  # fmt: skip
        # Diversity floor: variations differ by at least 2 cm per joint and frame on average.
        assert min(r["pairwise_joint_distance_m"]) > 0.02, r
        # At least 3 of 4 variations are closer to their example than any motion of another prompt.
        assert min(r["share_closer_to_example_than_other_prompts"]) >= 0.75, r


def test_shifting_a_kick_moves_it_by_the_requested_frames(effects):
    # Shift by a quarter of the 120-frame clip over the whole schedule (steps [0, 10)), with the
    # reference's noise moved along (the clean default). Only the kick does this reliably on the
    # current model; the other shift cases are reported in docs/editing.md.
    r = effects.shift("a person kicks", edit_effects.ALL, ratio=0.25, steps=(0, 10))
    print("a person kicks", "lags", r["lags"], "wanted", r["wanted_lag"])
    assert max(r["errors_of_length"]) <= 0.10, r  # within 10 % of the length, every seed
