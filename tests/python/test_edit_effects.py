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
    for reference, edited, word, group, measure in edit_effects.REPLACE_CASES:
        r = effects.replace(reference, edited, word, group, measure)
        print(edited, "margins", np.round(r["distance_margin"], 3), "active IoU", np.round(r["active_iou"], 2))
        assert all(r["retrieves_new_words"]), r
        assert min(r["distance_margin"]) > 0.05, r
        # In place: the new action is active where the old one was (paper: IoU >= 0.6), on average
        # over the seeds.
        assert np.mean(r["active_iou"]) >= 0.6, r


def test_emphasis_energy_rises_with_the_scale_for_several_actions(effects):
    # Raising both hands, the right hand, running and waving: the action's energy rises strictly
    # over scale 0 .. 2 (the add-on's emphasis -0.5 .. +0.5, spread into the other tokens) for
    # every seed.
    for prompt, word, group in edit_effects.EMPHASIS_CASES[:4]:
        r = effects.emphasis(prompt, word, group, knob="scale")
        print(prompt, "energy x1e4 per emphasis", np.round(np.array(r["energy"]) * 1e4, 2))
        assert r["monotonic"] == 1.0, r
        assert r["ratio_max_min"] > 1.5, r


def test_erasing_removes_the_action_inside_the_window_and_keeps_the_rest(effects):
    # Raising both hands, waving, raising the right hand, running, walking and bowing, erased from
    # the second half, anchored to the unedited take as the add-on runs it.
    for prompt, phrase, group, measure in edit_effects.ERASE_CASES[:6]:
        r = effects.erase(prompt, phrase, group, measure)
        print(prompt, measure, "left inside / baseline", np.round(r["left_inside"], 2),
              "joint change before the window (m)", np.round(r["mean_joint_change_outside_m"], 3))  # fmt: skip
        # Less than 60 % of the action is left in the window: of the held pose's distance from a
        # standing take, or of the movement's energy.
        assert max(r["left_inside"]) < 0.6, r
        # The rest stays the take: under 3 cm per joint on average before the window's feather.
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


def test_shifting_moves_the_action_by_the_requested_frames(effects):
    # Shift by a quarter of the 120-frame clip over the whole schedule (steps [0, 10)), with the
    # reference's noise and cross-attention queries moved along (the clean default): raised hands
    # (held poses, read from their distance from a standing take) and a kick. The bow, which does
    # not follow yet, is reported in docs/editing.md.
    for prompt, group, measure in [c for c in edit_effects.SHIFT_CASES if c[0] != "a person bows"]:
        r = effects.shift(prompt, group, measure, ratio=0.25, steps=(0, 10))
        print(prompt, "lags", r["lags"], "wanted", r["wanted_lag"])
        assert max(r["errors_of_length"]) <= 0.10, r  # within 10 % of the length, every seed


def test_grounding_puts_the_action_inside_the_mask(effects):
    # Raising both hands, the left hand, the right hand, bowing, waving and running, each grounded
    # by its phrase to [60, 100) and to [20, 60) of 120 frames with the default strength: active
    # frames IoU >= 0.6, every seed.
    for prompt, word, group, measure in edit_effects.GROUND_CASES[:6]:
        for mask in edit_effects.GROUND_MASKS:
            r = effects.ground(prompt, word, group, measure, frames=mask)
            print(prompt, mask, "IoU", np.round(r["iou_grounded"], 2), "without", np.round(r["iou_baseline"], 2))
            assert min(r["iou_grounded"]) >= 0.6, r


def test_grounding_a_walk_stops_it_outside_the_mask(effects):
    # Walking is the hardest: a walk that starts in the mask sometimes also starts early. IoU >= 0.6
    # on average over seeds and both masks, and no take below 0.5.
    prompt, word, group, measure = edit_effects.GROUND_CASES[6]
    ious = []
    for mask in edit_effects.GROUND_MASKS:
        r = effects.ground(prompt, word, group, measure, frames=mask)
        print(prompt, mask, "IoU", np.round(r["iou_grounded"], 2), "without", np.round(r["iou_baseline"], 2))
        ious += r["iou_grounded"]
    assert np.mean(ious) >= 0.6 and min(ious) >= 0.5, ious
