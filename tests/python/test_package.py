"""The `motionclr` package's modules of engine knowledge (native/python/motionclr: constants, words,
plans, counting, inverse_retarget), checked against the engine itself on the default model: its
frame rate and lengths, its skeleton, its tokenizer, its edit-plan parser, its attention maps."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
SOURCES = REPO / "native" / "python" / "motionclr"
MODEL = REPO / "models" / "motionclr-default.safetensors"
RIGS = REPO / "rigs"


@pytest.fixture(scope="module")
def engine(motionclr_module, minilm_path):
    return motionclr_module.Engine(str(MODEL))


@pytest.fixture(scope="module")
def walk(engine):
    """A motion of the default model (joints [T, 22, 3] in the engine's convention)."""
    return engine.generate("a person walks forward.", frames=60, seed=4, steps=4, threads=2)["joints"][0]


def _bones(joints, parents):
    return np.stack([np.linalg.norm(joints[:, i] - joints[:, p], axis=-1) for i, p in enumerate(parents) if p >= 0], 1)


# ---- the package as built -----------------------------------------------------------------


def test_the_build_holds_every_module_of_the_sources(motionclr_module):
    built = pathlib.Path(motionclr_module.__file__).parent
    sources = sorted(p.name for p in SOURCES.glob("*.py"))
    assert {"__init__.py", "constants.py", "words.py", "plans.py", "counting.py", "inverse_retarget.py"} <= set(sources)
    for name in sources:
        assert (built / name).read_bytes() == (SOURCES / name).read_bytes(), f"build/python/motionclr/{name} is stale"
    for name in ("constants", "words", "plans", "counting", "inverse_retarget"):
        assert getattr(motionclr_module, name).__name__ == f"motionclr.{name}"


def test_pure_modules_load_without_the_compiled_module():
    """addon/native.py's pure() (what the add-on reads while Blender registers it) imports the
    package's pure-Python files without importing motionclr or its compiled core."""
    script = (
        "import importlib.util, json, sys\n"
        f"spec = importlib.util.spec_from_file_location('addon_native', {str(REPO / 'addon' / 'native.py')!r})\n"
        "native = importlib.util.module_from_spec(spec); spec.loader.exec_module(native)\n"
        "plans, constants = native.pure('plans'), native.pure('constants')\n"
        "print(plans.__name__, constants.FPS, plans.emphasis_scale(0.2), native.pure('inverse_retarget').LEG)\n"
        "print(json.dumps(sorted(m for m in sys.modules if 'motionclr' in m)))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MOTIONCLR_PYTHON_DIR", "PYTHONPATH")}
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    first, loaded = r.stdout.splitlines()
    assert first == "_motionclr_pure.plans 20.0 1.4 (1, 4, 7)"
    loaded = json.loads(loaded)
    assert "_motionclr_pure.inverse_retarget" in loaded
    assert all(m.startswith("_motionclr_pure") for m in loaded), loaded  # neither motionclr nor its core


# ---- constants ----------------------------------------------------------------------------


def test_constants_are_the_engines(motionclr_module, engine):
    c = motionclr_module.constants
    assert (engine.fps, engine.min_frames, engine.max_frames) == (c.FPS, c.MIN_FRAMES, c.MAX_FRAMES)
    assert (c.MIN_SECONDS, c.MAX_SECONDS) == (1.0, 9.8)
    assert (motionclr_module.FPS, motionclr_module.JOINT_NAMES, motionclr_module.PARENTS) == (
        c.FPS, c.JOINT_NAMES, c.PARENTS)  # fmt: skip
    assert len(c.JOINT_NAMES) == len(c.PARENTS) == len(c.BONE_LENGTHS) == 22
    with pytest.raises(motionclr_module.Error):
        engine.generate("a person walks.", frames=c.MAX_FRAMES + 1, steps=1)
    with pytest.raises(motionclr_module.Error):
        engine.generate("a person walks.", frames=c.MIN_FRAMES - 1, steps=1)


def test_skeleton_is_the_hierarchy_the_engine_writes(motionclr_module, walk):
    """The BVH the engine writes names the joints and nests them as JOINT_NAMES and PARENTS say."""
    c = motionclr_module.constants
    bvh = motionclr_module.joints_to_bvh(walk, c.FPS)
    parent_of, stack, pending = {}, [], None
    for line in bvh.split("MOTION")[0].splitlines():
        words = line.split()
        if words[:1] in (["ROOT"], ["JOINT"]):
            pending = words[1]
            parent_of[pending] = stack[-1] if stack else None
        elif words[:1] == ["End"]:
            pending = stack[-1]  # an end site: its braces nest under the joint it ends
        elif words == ["{"]:
            stack.append(pending)
        elif words == ["}"]:
            stack.pop()

    # The BVH names joints as native/src/motion/skeleton.cpp does; bone maps say spine1, left_collar.
    def name(j):
        return None if j is None else j.replace("spine_", "spine").replace("clavicle", "collar")

    parent_of = {name(j): name(p) for j, p in parent_of.items()}
    assert sorted(parent_of) == sorted(c.JOINT_NAMES)
    assert parent_of == {j: c.JOINT_NAMES[p] if p >= 0 else None for j, p in zip(c.JOINT_NAMES, c.PARENTS)}
    assert f"Frame Time: {1 / c.FPS:.6f}" in bvh


def test_bone_lengths_are_the_engines_target_skeleton(motionclr_module, walk):
    """A motion read by the engine (joints_to_features) comes back with BONE_LENGTHS."""
    c = motionclr_module.constants
    back = motionclr_module.features_to_joints(motionclr_module.joints_to_features(walk))
    lengths = _bones(back, c.PARENTS)
    np.testing.assert_allclose(lengths, np.broadcast_to(c.BONE_LENGTHS[1:], lengths.shape), atol=2e-4)


# ---- inverse retarget ---------------------------------------------------------------------


def test_inverse_retarget_undoes_the_placement_of_a_rig_in_centimetres(motionclr_module, walk):
    ir = motionclr_module.inverse_retarget
    # The retarget's placement onto a Blender rig ((x, y, z) -> (x, -z, y)), on a rig 1.2 times the
    # engine's size modelled in centimetres: what reading the rig's bones gives back.
    blender = np.stack([walk[..., 0], -walk[..., 2], walk[..., 1]], axis=-1) * 120.0
    joints = ir.from_blender(blender)
    assert joints.dtype == np.float32
    leg = ir.leg_length(joints)
    np.testing.assert_allclose(leg, 120.0 * ir.leg_length(walk), rtol=1e-5)
    engine_joints = ir.to_engine(joints, leg)
    np.testing.assert_allclose(ir.leg_length(engine_joints), ir.ENGINE_LEG_LENGTH, rtol=1e-5)
    np.testing.assert_allclose(engine_joints, walk * (ir.ENGINE_LEG_LENGTH / ir.leg_length(walk)), atol=1e-5)
    # The engine reads it as the motion it was: the same features, up to the legs' scale.
    np.testing.assert_allclose(motionclr_module.joints_to_features(engine_joints),
                               motionclr_module.joints_to_features(walk), atol=2e-3)  # fmt: skip


def test_inverse_retarget_scales_to_the_leg_length_it_is_given(motionclr_module, walk):
    ir = motionclr_module.inverse_retarget
    c = motionclr_module.constants
    assert ir.ENGINE_LEG_LENGTH == c.BONE_LENGTHS[4] + c.BONE_LENGTHS[7]
    half = ir.to_engine(walk, ir.leg_length(walk), engine_leg_length=0.5)
    np.testing.assert_allclose(ir.leg_length(half), 0.5, rtol=1e-5)
    np.testing.assert_allclose(ir.leg_length(walk, frame=30), ir.leg_length(walk, frame=30), rtol=0)
    with pytest.raises(ValueError, match="no length"):
        ir.to_engine(np.zeros((3, 22, 3), np.float32), 0.0)


def test_stand_ins_are_the_nearest_mapped_ancestors(motionclr_module):
    ir = motionclr_module.inverse_retarget
    names = motionclr_module.constants.JOINT_NAMES
    generic = json.loads((RIGS / "generic.json").read_text())["bones"]
    bone_map = {j: bones[0] for j, bones in generic.items() if bones}
    assert "spine2" not in bone_map  # the generic preset has no middle spine bone
    stand = ir.stand_ins(bone_map)
    assert stand[names.index("spine2")] == "spine1"
    assert all(stand[i] == j for i, j in enumerate(names) if j in bone_map)
    mixamo = json.loads((RIGS / "mixamo.json").read_text())["bones"]
    assert ir.stand_ins({j: b[0] for j, b in mixamo.items()}) == list(names)
    assert ir.stand_ins({"pelvis": "Hips"}) == ["pelvis"] * 22


# ---- words and plans ----------------------------------------------------------------------


def test_phrases_of_a_tokenized_prompt(motionclr_module, engine):
    w = motionclr_module.words
    words = engine.tokenize("A person raises both hands, and then walks forward.")["words"]
    texts = [x["text"] for x in words]
    raises, walks = texts.index("raises"), texts.index("walks")
    assert w.phrase_span(words, raises) == (raises, texts.index(","))
    assert w.phrase_span(words, walks) == (walks, texts.index("."))
    assert w.phrase_span(words, len(words) - 1) == (len(words) - 1, len(words))
    assert [t for t in texts if not w.is_word(t)] == [",", "."]
    assert [t for t in texts if w.may_be_action(t)] == ["raises", "both", "walks"]
    assert w.first_word(words) == 0 and w.first_word([{"text": ","}, {"text": "go"}]) == 1


def test_emphasis_scale(motionclr_module):
    plans = motionclr_module.plans
    assert [plans.emphasis_scale(e) for e in (-0.6, -0.5, 0.0, 0.2, 0.5)] == [0.0, 0.0, 1.0, 1.4, 2.0]


def test_plan_of_per_word_edits_keeps_one_row(motionclr_module, engine):
    plans = motionclr_module.plans
    prompt = "a person raises both hands and then walks forward."
    controls = [
        plans.WordControl(2, "raises", emphasis=0.2, erase=True),
        plans.WordControl(7, "walks", ground=True, ground_range=(10, 30)),
    ]
    prompts, plan, edited = plans.build(prompt, 60, controls, engine.tokenize)
    assert (prompts, edited) == ([prompt], 0)
    kinds = [(e["type"], e["word"]) for e in plan["edits"]]
    # erase acts on the whole phrase "raises both hands"; grounding on "walks forward" (the full stop ends it)
    assert kinds == [("emphasize", 2), ("erase", 2), ("erase", 3), ("erase", 4), ("ground", 7), ("ground", 8)]
    assert plan["edits"][0]["scale"] == 1.4
    assert all(e["frames"] == [0, 60] for e in plan["edits"] if e["type"] == "erase")
    assert motionclr_module._motionclr.edit_plan(plan)["edits"][4]["frames"] == [10, 30]  # the engine's parser takes it
    out = engine.generate(prompts, frames=60, seed=2, steps=2, threads=2, edits=plan)
    assert out["joints"].shape == (1, 60, 22, 3)


def test_plan_rows_for_replace_shift_style_and_partial_erase(motionclr_module, engine):
    plans = motionclr_module.plans
    prompt = "a person walks forward slowly."
    words = [w["text"] for w in engine.tokenize(prompt)["words"]]
    replace = [plans.WordControl(words.index("walks"), "walks", replace=" jumps "),
               plans.WordControl(words.index("slowly"), "slowly", emphasis=-0.25)]  # fmt: skip
    prompts, plan, edited = plans.build(
        prompt, 40, replace, engine.tokenize, shift_frames=5, style_prompt="a person dances"
    )
    assert prompts == [prompt, "a person jumps forward slowly.", "a person dances"]
    assert edited == 1
    assert [e["type"] for e in plan["edits"]] == ["replace", "shift", "style", "emphasize"]
    assert plan["edits"][2] == {"type": "style", "reference": 2, "rows": [1]}
    assert plan["edits"][3] == {"type": "emphasize", "word": 4, "scale": 0.5, "rows": [1]}
    out = engine.generate(prompts, frames=40, seed=2, steps=2, threads=2, edits=plan)
    assert out["joints"].shape[0] == 3
    # A partial erase of a plain take keeps the take: the prompt runs unedited as row 0 (the anchor).
    erase = [plans.WordControl(2, "walks", erase=True, erase_range=(10, 30), phrase=False)]
    prompts, plan, edited = plans.build(prompt, 40, erase, engine.tokenize)
    assert (prompts, edited) == ([prompt, prompt], 1)
    assert plan["edits"] == [{"type": "erase", "word": 2, "frames": [10, 30], "rows": [1], "anchor": 0}]
    motionclr_module._motionclr.edit_plan(plan)
    with pytest.raises(ValueError, match="empty frame range"):
        plans.build(prompt, 40, [plans.WordControl(2, "walks", erase=True, erase_range=(30, 10))], engine.tokenize)
    with pytest.raises(ValueError, match="not in the prompt"):
        plans.build(prompt, 40, [plans.WordControl(40, "x", emphasis=0.1)], engine.tokenize)


def test_emphasis_of_a_word_acting_on_part_of_the_take_stays_there(motionclr_module, engine):
    """A word measured to act on part of the take (under LOCAL_SHARE of it) is emphasised in those
    frames only, anchored to the unedited prompt; over (nearly) the whole take, or when the word's
    activity is unknown, the emphasis is the whole-take one."""
    plans = motionclr_module.plans
    prompt = "a person walks forward, then waves the right hand."
    waves = [w["text"] for w in engine.tokenize(prompt)["words"]].index("waves")
    prompts, plan, edited = plans.build(prompt, 120, [plans.WordControl(waves, "waves", 0.4, active=(63, 106))],
                                        engine.tokenize)  # fmt: skip
    assert (prompts, edited) == ([prompt, prompt], 1)
    assert plan["edits"] == [{"type": "emphasize", "word": waves, "scale": 1.8, "rows": [1], "frames": [63, 106],
                              "anchor": 0}]  # fmt: skip
    bound = motionclr_module._motionclr.edit_plan(plan)["edits"][0]
    assert bound["spread"] == "auto"
    for active in (None, (0, 120), (5, 110)):
        prompts, plan, edited = plans.build(prompt, 120, [plans.WordControl(waves, "waves", 0.4, active=active)],
                                            engine.tokenize)  # fmt: skip
        assert (prompts, edited) == ([prompt], 0) and "anchor" not in plan["edits"][0], active
    # With a reference row (a replaced word) the emphasis stays whole-take: row 0 is the reference.
    walks = [plans.WordControl(2, "walks", replace="runs"), plans.WordControl(waves, "waves", 0.4, active=(63, 106))]
    prompts, plan, edited = plans.build(prompt, 120, walks, engine.tokenize)
    assert "anchor" not in plan["edits"][-1]


def test_variations_plan(motionclr_module, engine):
    plans = motionclr_module.plans
    prompts, plan, rows = plans.variations("a person bows", 3, 10, seed=7)
    assert prompts == ["a person bows"] * 4 and rows == [1, 2, 3]
    assert plan["edits"] == [{"type": "variations", "example": 0, "rows": [1, 2, 3], "steps": [5, 6], "seed": 7}]
    assert json.loads(plans.dumps(plan)) == plan
    assert motionclr_module._motionclr.edit_plan(plan)["edits"][0]["type"] == "variations"
    with pytest.raises(ValueError):
        plans.variations("a person bows", 0, 10)


# ---- counting -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def captured(engine):
    prompt = "a person jumps twice, then waves the right hand."
    return engine.generate(prompt, frames=80, seed=3, steps=4, threads=2, capture_attention=True), 80


def test_reading_a_captured_run(motionclr_module, captured):
    counting = motionclr_module.counting
    out, frames = captured
    a = counting.read(out, frames)
    words = out["tokens"][0]["words"]
    assert a["words"] == [w["text"] for w in words]
    assert a["word_matrix"].shape == (frames, len(words)) and a["self"].shape == (frames, frames)
    assert sorted(k.split(":")[1] for k in a["counts"]) == ["jumps", "waves"]  # the actions only
    assert all(isinstance(v, int) and v >= 0 for v in a["counts"].values())
    native = motionclr_module._motionclr
    assert a["whole"] == native.count_actions(np.ascontiguousarray(a["self"]))["rounded"]
    for w, act in zip(words, a["activity"]):
        if not motionclr_module.words.is_word(w["text"]):
            assert act is None
        elif act is not None:
            assert 0 <= act[0] < act[1] <= frames and 0 < act[2] <= 1
    assert max(act[2] for act in a["activity"] if act) == 1.0


def test_one_threshold_the_engines_alignment_threshold(motionclr_module, captured):
    """ACTIVE is the threshold the engine's own alignment metric reads word attention with."""
    counting = motionclr_module.counting
    out, frames = captured
    cross, padded = counting.finest(out["attention"], "cross", 0)
    jumps = next(w for w in out["tokens"][0]["words"] if w["text"] == "jumps")
    curve = counting.word_curve([cross], jumps, frames, padded)
    activity = motionclr_module._motionclr.motion_activity(out["joints"][0], "energy")[:frames]
    r = motionclr_module._motionclr.alignment_iou(list(map(float, curve)), list(map(float, activity)))
    assert r["word_active"] == list(counting.active(curve))
    assert r["motion_active"] == list(counting.active(activity))
    on = np.flatnonzero(counting.active(curve))
    index = out["tokens"][0]["words"].index(jumps)
    assert counting.read(out, frames)["activity"][index][:2] == [int(on[0]), int(on[-1]) + 1]


def test_finest_maps_and_word_curves(motionclr_module, captured):
    counting = motionclr_module.counting
    out, frames = captured
    self_map, size = counting.finest(out["attention"], "self", 0)
    finest = [
        m["map"] for m in out["attention"] if m["kind"] == "self" and m["conditional"] and m["map"].shape[0] == size
    ]
    assert size == max(m["map"].shape[0] for m in out["attention"]) and len(finest) >= 1
    np.testing.assert_allclose(self_map, np.mean(finest, axis=0), rtol=1e-6)
    word = out["tokens"][0]["words"][2]
    cross = [m["map"] for m in out["attention"] if m["kind"] == "cross" and m["row"] == 0]
    tokens = list(range(word["token_begin"], word["token_end"]))
    each = [motionclr_module.word_attention_curve(m, tokens, frames, size) for m in cross]
    np.testing.assert_allclose(counting.word_curve(cross, word, frames, size), np.mean(each, axis=0), rtol=1e-6)
    with pytest.raises(RuntimeError, match="no self-attention maps"):
        counting.finest(out["attention"], "self", row=1)
