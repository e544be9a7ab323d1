"""The q/k/v edits and the released settings against an independent PyTorch reference.

The engine runs a plan on the small random model; the reference (training/model/official_edits.py,
written from spec section 5 and docs/editing.md) runs the same plan on the same weights in double
precision through the model's q/k/v and probability hooks, from the same initial noise with the
same scheduler (training.model.diffusion). Outputs, and the captured attention maps, must agree to an
NMSE of 1e-8 (float32 against float64 gives about 1e-11). An edit must move the output by more
than 10x that bound (EFFECT), in the output or in a captured map, or the comparison could not tell
the edit from no edit.

The random model amplifies its input at every step (outputs reach about 1e17 after 6 steps and
1e30 after 12); the NMSE is relative, and the captured maps (softmax probabilities) are bounded,
so both stay meaningful.

Covered: each released setting with its defaults (reweighting_attn, erasing_motion, manipulation,
time_shift, example_based, style_tranfer), all six at once, 12 steps so the released counter wraps,
other time-shift ratios and the released failure cases, and the clean style, shift (odd lengths,
odd ratios, segments) and variations. The example-based shuffle is Fisher-Yates on the project's
generator; the Python port of that generator is checked against the engine's own noise first.
"""

import numpy as np
import pytest
import torch

from training.model.diffusion import make_scheduler
from training.model.official_edits import ProjectRng, ReferenceEdits, released_time_shift, shuffled
from training.model.text_encoders import MiniLMEncoder

A = "a person walks forward slowly"
B = "a person quickly runs forward"
C = "someone jumps twice"
BOUND = 1e-8
EFFECT = 1e-7


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


def noise(rows, frames, seed):
    return np.random.default_rng(seed).standard_normal((rows, frames, 263)).astype(np.float32)


def padded(frames, levels=2):
    m = 2**levels
    return (frames + m - 1) // m * m


@pytest.fixture(scope="module")
def engine(motionclr_module, small_model_file):
    return motionclr_module.Engine(str(small_model_file[0]))


@pytest.fixture(scope="module")
def encoder(small_model_file):
    return MiniLMEncoder(max_tokens=small_model_file[1].cfg.max_tokens)


def engine_run(engine, prompts, frames, steps, x, plan, capture_steps=None, guidance=2.5):
    kw = {"guidance": guidance}
    if capture_steps is not None:
        kw.update(capture_attention=True, capture_steps=capture_steps)
    out = engine.generate(
        prompts, frames=frames, steps=steps, sampler="dpmpp", threads=2, initial_noise=x, edits=plan, **kw
    )
    maps = {(a["step"], a["layer"], a["kind"], a["row"]): a["map"] for a in out.get("attention", [])}
    return out["normalized"], maps


def reference_run(model, encoder, prompts, frames, steps, x_init, plan, capture_steps=(), guidance=2.5):
    """The plan through the reference hooks; also the head-averaged maps of the conditional rows
    after every edit (the engine's capture runs last, so it sees the same maps). Guidance 1 runs
    the plain forward, as the engine does."""
    b = len(prompts)
    pad = padded(frames, model.cfg.levels)
    edits = ReferenceEdits(plan, b, frames, pad, cfg=guidance != 1.0, max_tokens=model.cfg.max_tokens)
    maps = {}

    def probs_hook(kind, layer, probs, rows):
        p = edits.probs_hook(kind, layer, probs, rows)
        p = probs if p is None else p
        if edits.iteration in capture_steps:
            for pos, r in enumerate(rows.tolist()):
                if r < b:
                    maps[(edits.iteration, layer, kind, r)] = p[pos].mean(0).numpy()
        return p

    m = model.double()
    try:
        m.set_qkv_hook(edits.qkv_hook)
        m.set_attention_hook(probs_hook)
        with torch.no_grad():
            feats, _ = encoder.encode(prompts)
            cond = m.encode_text(feats.double())
            sched = make_scheduler("dpmpp", steps)
            x = torch.from_numpy(edits.initial_noise(x_init).astype(np.float64))
            for i, t in enumerate(sched.timesteps):
                edits.iteration = i
                tt = torch.full((b,), int(t), dtype=torch.long)
                if guidance == 1.0:
                    x0 = m(x, tt, cond=cond)
                else:
                    x0 = m.forward_with_cfg(x, tt, cond, guidance)
                x = sched.step(x0, t, x).prev_sample
    finally:
        m.set_qkv_hook(None)
        m.set_attention_hook(None)
        model.float()
    return x.numpy(), maps


def compare(
    engine, small_model_file, encoder, prompts, frames, steps, plan, seed, capture_steps=(), label="", guidance=2.5
):
    """Engine against reference: returns (engine output, reference output, unedited engine output,
    effect), effect being how far the edit moved the output or a captured map (the larger NMSE)."""
    model = small_model_file[1]
    x = noise(len(prompts), frames, seed)
    cap = list(capture_steps) or None
    out, emaps = engine_run(engine, prompts, frames, steps, x, plan, cap, guidance)
    ref, rmaps = reference_run(model, encoder, prompts, frames, steps, x, plan, tuple(capture_steps), guidance)
    base, bmaps = engine_run(engine, prompts, frames, steps, x, None, cap, guidance)
    err = nmse(out, ref)
    worst_map = 0.0
    effect = nmse(base, ref)
    if capture_steps:
        assert set(emaps) == set(rmaps), sorted(set(emaps) ^ set(rmaps))[:5]
        worst_map = max(nmse(emaps[k], rmaps[k]) for k in rmaps)
        effect = max(effect, max(nmse(bmaps[k], rmaps[k]) for k in rmaps))
    print(
        f"{label or plan}: output nmse {err:.3e}, worst map nmse {worst_map:.3e} ({len(rmaps)} maps), "
        f"edit effect {effect:.1e}"
    )
    assert err <= BOUND
    assert worst_map <= BOUND
    return out, ref, base, effect


# ---- the generator port ----------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 3, 200, 2**40 + 7])
def test_generator_port_reproduces_the_engine_noise(engine, seed):
    # The engine's x_T is ProjectRng(seed)'s normals rounded to float, row by row, frame by frame.
    frames = 20
    drawn = engine.generate(A, frames=frames, steps=1, seed=seed, threads=2)["normalized"]
    x = np.array(ProjectRng(seed).normals(frames * 263), np.float32).reshape(1, frames, 263)
    given = engine.generate(A, frames=frames, steps=1, seed=seed, threads=2, initial_noise=x)["normalized"]
    assert np.array_equal(drawn, given)


def test_shuffle_is_a_permutation_and_depends_on_the_seed():
    for n in range(1, 12):
        assert sorted(shuffled(n, 200)) == list(range(n))
    assert shuffled(8, 200) != shuffled(8, 215)
    assert shuffled(8, 200) == shuffled(8, 200)


def test_released_time_shift_reassembles_or_fails_like_the_release():
    x = torch.arange(10.0)[:, None]
    assert released_time_shift(x, 0.3)[:, 0].tolist() == [3, 4, 5, 6, 7, 8, 9, 0, 1, 2]
    for t, ratio in ((9, 0.5), (10, 1.0), (10, 0.25)):
        with pytest.raises(ValueError, match="cannot reassemble"):
            released_time_shift(torch.zeros(t, 1), ratio)


# ---- the released settings ---------------------------------------------------------------------

# 80 frames: layers of 80, 40 and 20 frames (4, 2 and 1 chunks of 20 for example_based; every
# layer halves for time_shift). 12 steps: the counter runs 1..10, then 1, 2.
OFFICIAL = [
    ("reweighting_attn", {"type": "reweighting_attn", "idx": 2, "weight": 0.2}),
    ("reweighting_attn per row", {"type": "reweighting_attn", "idx": [1, 3, 0], "weight": -0.15}),
    ("erasing_motion", {"type": "erasing_motion"}),
    ("erasing_motion idx 2", {"type": "erasing_motion", "idx": 2, "weight": 0.3, "time_start": 0.2}),
    ("manipulation", {"type": "manipulation"}),
    ("time_shift", {"type": "time_shift"}),
    ("example_based", {"type": "example_based"}),
    ("example_based chunk 10 step 10", {"type": "example_based", "chunk_size": 10, "steps_end": 10}),
    ("style_tranfer", {"type": "style_tranfer"}),
]


@pytest.mark.parametrize("label,edit", OFFICIAL, ids=[o[0] for o in OFFICIAL])
def test_released_setting_matches_the_reference(engine, small_model_file, encoder, label, edit):
    plan = {"mode": "official", "edits": [edit]}
    # Capture edited steps, free ones and a wrapped one (iteration 10 is counter step 1).
    out, ref, base, effect = compare(
        engine, small_model_file, encoder, [A, B, C], 80, 12, plan, seed=21, capture_steps=(0, 5, 9, 10), label=label
    )
    assert effect > EFFECT  # the edit did something
    if edit["type"] in ("style_tranfer", "time_shift", "manipulation", "erasing_motion"):
        # Row 1 is the only written row (reweighting also writes row 0, example_based every row).
        assert np.array_equal(out[0], base[0]) and np.array_equal(out[2], base[2])


def test_reweighting_default_weight_changes_nothing(engine, small_model_file, encoder):
    plan = {"mode": "official", "edits": [{"type": "reweighting_attn", "idx": 2}]}
    out, ref, base, effect = compare(engine, small_model_file, encoder, [A, B], 40, 4, plan, seed=22, label="weight 0")
    assert np.array_equal(out, base)


def test_all_released_settings_together_match_the_reference(engine, small_model_file, encoder):
    plan = {
        "mode": "official",
        "edits": [
            {"type": "style_tranfer"},
            {"type": "erasing_motion", "idx": 3},
            {"type": "time_shift", "ratio": 0.25, "steps_end": 2},
            {"type": "manipulation", "word_idx": 1},
            {"type": "reweighting_attn", "idx": 1, "weight": 0.1},
            {"type": "example_based", "steps_end": 3},
        ],
    }
    compare(engine, small_model_file, encoder, [A, B], 80, 12, plan, seed=23, capture_steps=(1, 2, 11), label="all six")


@pytest.mark.parametrize("frames,ratio", [(80, 0.25), (80, 0.75), (40, 0.1), (64, 0.125)])
def test_released_time_shift_other_ratios(engine, small_model_file, encoder, frames, ratio):
    plan = {"mode": "official", "edits": [{"type": "time_shift", "ratio": ratio}]}
    compare(engine, small_model_file, encoder, [A, B], frames, 12, plan, seed=24, label=f"time_shift {frames}/{ratio}")


@pytest.mark.parametrize("frames,ratio", [(36, 0.5), (40, 1.0), (40, 0.15), (40, -0.25)])
def test_released_time_shift_failures_are_reported_by_both(
    engine, small_model_file, encoder, motionclr_module, frames, ratio
):
    plan = {"mode": "official", "edits": [{"type": "time_shift", "ratio": ratio}]}
    x = noise(2, frames, 25)
    with pytest.raises(motionclr_module.Error, match="cannot reassemble"):
        engine_run(engine, [A, B], frames, 2, x, plan)
    with pytest.raises(ValueError, match="cannot reassemble"):
        reference_run(small_model_file[1], encoder, [A, B], frames, 2, x, plan)


def test_released_settings_with_one_prompt_edit_its_unconditional_copy(engine, small_model_file, encoder):
    # With B = 1, self-attention row 1 is the prompt's unconditional copy (spec 5.0).
    plan = {"mode": "official", "edits": [{"type": "style_tranfer"}, {"type": "example_based", "steps_end": 2}]}
    out, ref, _, effect = compare(engine, small_model_file, encoder, [A], 60, 12, plan, seed=26, label="one prompt")
    # Only the unconditional copy is edited, which is not captured, and its effect on the guided
    # output is small (about 1e-7): it must still be far above the engine/reference difference.
    assert effect > 1000 * nmse(out, ref)


def test_released_settings_without_guidance_read_counter_zero(engine, small_model_file, encoder):
    # The plain forward never advances the released counter, which reads 0: "<= end" edits run at
    # every step, and so does example_based with steps_end 0 (== 0). Self-attention row 1 is
    # prompt 1 (there are no unconditional copies).
    plan = {
        "mode": "official",
        "edits": [
            {"type": "style_tranfer", "steps_end": 1},
            {"type": "example_based", "steps_end": 0},
            {"type": "manipulation", "steps_end": 0, "steps_end_crossattn": 0},
            {"type": "reweighting_attn", "idx": 0, "weight": 0.1},
        ],
    }
    out, ref, base, effect = compare(
        engine, small_model_file, encoder, [A, B], 40, 6, plan, seed=27, capture_steps=(3,), label="guidance 1",
        guidance=1.0,
    )  # fmt: skip
    assert effect > EFFECT


# ---- clean q/k/v edits ---------------------------------------------------------------------------

CLEAN = [
    ("style", 40, [{"type": "style"}]),
    ("style unconditional, ref 2", 45, [{"type": "style", "reference": 2, "rows": [0, 1], "unconditional": True}]),
    ("style steps/layers", 51, [{"type": "style", "steps": [1, None], "layers": [2, 7]}]),
    ("shift default ratio, odd canvas", 51, [{"type": "shift"}]),
    ("shift 1/3", 37, [{"type": "shift", "ratio": 1 / 3}]),
    ("shift 0.77 unconditional", 99, [{"type": "shift", "ratio": 0.77, "unconditional": True}]),
    ("shift -0.45", 45, [{"type": "shift", "ratio": -0.45, "steps": [0, 6]}]),
    ("shift 2.3", 43, [{"type": "shift", "ratio": 2.3}]),
    (
        "shift offset -7 segment, self",
        41,
        [{"type": "shift", "reference": 1, "row": 1, "offset": -7, "frames": [5, 19]}],
    ),
    ("shift window", 50, [{"type": "shift", "offset": 9, "window": [0.25, 0.6], "rows": [1, 2]}]),
    ("shift segment to end", 47, [{"type": "shift", "offset": 5, "frames": [30, None]}]),
    ("shift self-attention only", 40, [{"type": "shift", "ratio": 0.25, "cross": False}]),
    ("variations", 120, [{"type": "variations"}]),
    ("variations chunk 7", 77, [{"type": "variations", "chunk": 7, "steps": [0, 3], "unconditional": True}]),
    (
        "variations clip chunk",
        99,
        [{"type": "variations", "example": 1, "chunk": 13, "chunk_unit": "clip", "seed": 5, "seed_stride": 3}],
    ),
    (
        "style + variations + shift",
        61,
        [
            {"type": "shift", "ratio": 0.3, "steps": [0, 2]},
            {"type": "variations", "rows": [2], "chunk": 5, "steps": [1, 3]},
            {"type": "style", "steps": [0, 4]},
        ],
    ),
]


@pytest.mark.parametrize("label,frames,plan", CLEAN, ids=[c[0] for c in CLEAN])
def test_clean_qkv_edit_matches_the_reference(engine, small_model_file, encoder, label, frames, plan):
    out, ref, base, effect = compare(
        engine, small_model_file, encoder, [A, B, C], frames, 6, plan, seed=31, capture_steps=(0, 5), label=label
    )
    assert effect > EFFECT


def test_clean_shift_moves_the_cross_attention_queries_too(engine, small_model_file, encoder):
    # The default ("cross": true) and the self-attention-only shift both match the reference (the
    # cases above) and differ from each other: the moved cross-attention queries change the take.
    runs = {}
    for cross in (True, False):
        plan = [{"type": "shift", "ratio": 0.25, "cross": cross}]
        runs[cross] = engine.generate([A, B], frames=40, steps=6, seed=31, edits=plan, threads=2)["normalized"]
    assert float(np.abs(runs[True][1] - runs[False][1]).max()) > 1e-6
    assert np.array_equal(runs[True][0], runs[False][0])  # the reference row is not edited
