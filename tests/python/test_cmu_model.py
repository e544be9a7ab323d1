"""The shipped CMU fine-tune (models/motionclr-cmu.safetensors, issue 14 item 4): the bundled model
fine-tuned on the Bandai-Namco data plus the CMU library (docs/training.md "Session 22"). It is an
option beside the default, not the default: these tests check what it is sold as.

- it is the bundled model with only its action adapter trained, so every prompt that does not
  switch the adapter on generates the bundled model's take bit for bit;
- its card and metadata state both licences (CC BY-NC 4.0 binds the mix);
- prompts of the new actions switch the adapter on at the new data's guidance, and its takes pass
  the kinematic checks of training/eval/new_actions.py more often than the default's do.
"""

import json
import pathlib

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_MODEL = REPO / "models" / "motionclr-default.safetensors"
CMU_MODEL = REPO / "models" / "motionclr-cmu.safetensors"

pytestmark = pytest.mark.skipif(not CMU_MODEL.exists(), reason=f"{CMU_MODEL} is not in this checkout")


def _meta(path: pathlib.Path) -> dict:
    from training import finetune

    return finetune._read_meta(path)


def _sha256(path: pathlib.Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_only_the_adapter_differs_from_the_default():
    from safetensors.numpy import load_file

    from training.grow import adapter_masks
    from training.model.io import load_exported

    masks = {k: v.numpy() for k, v in adapter_masks(load_exported(DEFAULT_MODEL)[0]).items()}
    base, new = load_file(str(DEFAULT_MODEL)), load_file(str(CMU_MODEL))
    weights = [k for k in base if not k.startswith(("meta.", "known_actions."))]
    assert set(weights) <= set(new)
    for k in weights:
        keep = ~masks[k] if k in masks else np.ones(base[k].shape, bool)
        assert np.array_equal(base[k][keep], new[k][keep]), k
    changed = [k for k in masks if not np.array_equal(base[k], new[k])]
    assert len(changed) > 0.5 * len(masks), f"only {len(changed)} of {len(masks)} adapter tensors were trained"


def test_card_and_metadata_state_both_licences():
    meta = _meta(CMU_MODEL)
    assert meta["license"].startswith("CC BY-NC 4.0")
    finetune_meta = json.loads(meta["finetune"])
    licences = " | ".join(s["licence"] for s in finetune_meta["sources"])
    assert "Bandai" in licences and "mocap.cs.cmu.edu" in licences
    # the lineage's first weights (its teacher throughout) are the bundled default
    assert finetune_meta["teacher"]["sha256"] == _sha256(DEFAULT_MODEL)
    card = CMU_MODEL.with_suffix(".md").read_text()
    assert "CC BY-NC 4.0" in card and "mocap.cs.cmu.edu" in card and "non-commercial" in card.lower()


@pytest.fixture(scope="module")
def engines(motionclr_module, minilm_path):
    # both files find the text encoder beside them (minilm_path: models/minilm-l6-v2.safetensors)
    assert minilm_path.parent == CMU_MODEL.parent
    return motionclr_module.Engine(str(DEFAULT_MODEL)), motionclr_module.Engine(str(CMU_MODEL))


def test_new_actions_run_the_adapter_and_base_prompts_run_the_default(engines):
    default, cmu = engines
    prompts = ["A person jumps up and down on the spot.", "A person climbs up a ladder.",
               "A basketball player dribbles the ball forward.", "A person waves their left hand."]  # fmt: skip
    out = cmu.generate(prompts, frames=40, seed=0, threads=2, steps=4)
    assert list(out["adapter"]) == [True, True, True, False]
    new_guidance = json.loads(_meta(CMU_MODEL)["action_guidance"])
    assert out["guidance"][:3] == [max(new_guidance.values())] * 3
    assert out["guidance"][3] == default.default_guidance
    before = default.generate(prompts, frames=40, seed=0, threads=2, steps=4)  # the same batch: the same noise
    assert np.array_equal(np.asarray(out["features"])[3], np.asarray(before["features"])[3])
    assert not np.array_equal(np.asarray(out["features"])[0], np.asarray(before["features"])[0])


def test_new_actions_pass_their_checks_more_often_than_with_the_default(engines):
    from training.eval import new_actions

    results = {name: new_actions.run_check(path, threads=2) for name, path in
               (("default", DEFAULT_MODEL), ("cmu", CMU_MODEL))}  # fmt: skip
    rates = {name: r["per_action"] for name, r in results.items()}
    print("pass rates (jump, climb, sit, dribble):", rates)
    assert sum(rates["cmu"].values()) > sum(rates["default"].values())
    for action in ("jump", "dribble"):  # the default never does these (docs/training.md)
        assert rates["cmu"][action] > rates["default"][action], action
