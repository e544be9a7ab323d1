"""Visible effects of the attention edits on the trained default model (not a random one).

Measured by training/eval/edit_effects.py, which docs/editing.md's "Measured effects" table
comes from. Only the effects that the current default model shows reliably over several prompts
and seeds are asserted here, each with its margin; the others are reported in docs/editing.md
until the model is strong enough for them (the editing issue stays open for those).
"""

import pathlib

import numpy as np
import pytest

from training.eval import edit_effects

REPO = pathlib.Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "motionclr-default.safetensors"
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


def test_variations_differ_from_each_other_yet_stay_close_to_their_example(effects):
    for prompt in edit_effects.VARIATION_CASES:
        r = effects.variations(prompt, count=4)
        print(prompt, "pairwise m", np.round(r["pairwise_joint_distance_m"], 3),
              "closer", r["share_closer_to_example_than_other_prompts"])  # fmt: skip
        # Diversity floor: variations differ by at least 2 cm per joint and frame on average.
        assert min(r["pairwise_joint_distance_m"]) > 0.02, r
        # At least 3 of 4 variations are closer to their example than any motion of another prompt.
        assert min(r["share_closer_to_example_than_other_prompts"]) >= 0.75, r
