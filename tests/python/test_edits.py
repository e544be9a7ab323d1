"""Editing through attention, end to end through the engine on a small random model.

Invariants (weight 0 is the baseline bit for bit, zero-step replacement is two independent runs,
shift by 0 is the identity, paired edits touch only the edited row, every edit runs at every
length), and numerical agreement with the PyTorch reference driven through its probability hook
(emphasis and replacement in clean mode, reweighting and replacement in official mode).
Behaviour on a trained model (does emphasis make waving stronger?) is not tested here: the
default model is still training.
"""

import difflib
import json
import pathlib
import subprocess

import numpy as np
import pytest
import torch

from training.model.diffusion import make_scheduler
from training.model.text_encoders import MiniLMEncoder

A = "a person walks forward slowly"
B = "a person quickly runs forward"
C = "someone jumps twice"


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


@pytest.fixture(scope="module")
def engine(motionclr_module, small_model_file):
    return motionclr_module.Engine(str(small_model_file[0]))


@pytest.fixture(scope="module")
def native(motionclr_module):
    # The understanding helpers and edit_plan live in the extension (motionclr._motionclr).
    return getattr(motionclr_module, "_motionclr", motionclr_module)


def noise(rows, frames, seed=11):
    return np.random.default_rng(seed).standard_normal((rows, frames, 263)).astype(np.float32)


def gen(engine, prompts, frames, edits=None, x=None, steps=4, **kw):
    kw.setdefault("threads", 2)
    if x is not None:
        kw["initial_noise"] = x
    return engine.generate(prompts, frames=frames, steps=steps, sampler="dpmpp", edits=edits, **kw)["normalized"]


# ---- invariants --------------------------------------------------------------------------


def test_weight_zero_is_the_baseline_bit_for_bit(engine):
    x = noise(2, 40)
    base = gen(engine, [A, B], 40, x=x)
    for plan in (
        [{"type": "emphasize", "word": "person", "weight": 0.0}],
        {"mode": "clean", "edits": [{"type": "emphasize", "word": "walks", "weight": 0, "scale": 1, "rows": [0]}]},
        json.dumps([{"type": "erase", "word": "forward", "scale": 1.0, "weight": 0, "frames": [5, 30]}]),
        [{"type": "ground", "word": "runs", "curve": [1.0], "weight": 0.0}],
    ):
        assert np.array_equal(gen(engine, [A, B], 40, plan, x=x), base), plan
    on = gen(engine, [A, B], 40, [{"type": "emphasize", "word": "person", "weight": 0.3}], x=x)
    assert not np.array_equal(on, base)


def test_replacement_with_zero_steps_is_two_independent_generations(engine):
    x = noise(2, 44)
    ed = gen(engine, [A, B], 44, [{"type": "replace", "steps": [0, 0], "cross_steps": [0, 0]}], x=x)
    a = gen(engine, [A], 44, x=x[:1])
    b = gen(engine, [B], 44, x=x[1:])
    assert np.array_equal(ed[0], a[0])
    assert np.array_equal(ed[1], b[0])


def test_shift_by_zero_is_identity(engine):
    x = noise(1, 48)
    xx = np.concatenate([x, x])
    base = gen(engine, [A, A], 48, x=xx)
    for plan in (
        [{"type": "shift", "offset": 0}],
        [{"type": "shift", "ratio": 0.0, "unconditional": True}],
        [{"type": "shift", "offset": 0, "frames": [10, 30]}],
        [{"type": "shift", "reference": 1, "rows": [1], "offset": 0}],
    ):
        assert np.array_equal(gen(engine, [A, A], 48, plan, x=xx), base), plan
    shifted = gen(engine, [A, A], 48, [{"type": "shift", "offset": 12}], x=xx)
    assert not np.array_equal(shifted[1], base[1])


def test_anchored_erase_regenerates_only_its_window(engine, motionclr_module):
    x = noise(2, 48)
    base = gen(engine, [A, A], 48, x=x)
    plan = [{"type": "erase", "word": "walks", "frames": [20, 36], "anchor": 0, "rows": [1], "feather": 4}]
    out = gen(engine, [A, A], 48, plan, x=x)
    assert np.array_equal(out[0], base[0])  # the anchor is the unedited take
    # Outside the window and its 4-frame feather the edited row is the anchor's, bit for bit.
    assert np.array_equal(out[1][:15], out[0][:15]) and np.array_equal(out[1][41:], out[0][41:])
    assert not np.array_equal(out[1][20:36], out[0][20:36])
    # Its own noise is replaced by the anchor's: the result does not depend on it.
    y = x.copy()
    y[1] = noise(1, 48, seed=99)[0]
    assert np.array_equal(gen(engine, [A, A], 48, plan, x=y), out)
    # Its joints stand on the anchor's floor where it keeps the anchor's take: before the window
    # they are the anchor's, unsmoothed (after it the root has travelled its own path). In the
    # window they stand on their own floor: nothing sinks below it.
    j = engine.generate([A, A], frames=48, steps=4, sampler="dpmpp", edits=plan, initial_noise=x, threads=2,
                        smooth=False)["joints"]  # fmt: skip
    assert np.array_equal(j[1][:15], j[0][:15])
    assert j[1][20:36, :, 1].min() >= -1e-6
    for bad, words in (
        ([{"type": "erase", "word": "walks", "anchor": 0}], "needs frames or window"),
        ([{"type": "erase", "word": "walks", "frames": [2, 9], "anchor": 0, "rows": [0]}], "its own anchor"),
        ([{"type": "erase", "word": "walks", "frames": [2, 9], "anchor": 5}], "anchor 5"),
    ):
        with pytest.raises(motionclr_module.Error, match=words):
            gen(engine, [A, A], 48, bad, x=x)


def test_shift_moves_the_reference_noise_unless_told_not_to(engine):
    """ "noise": "moved" is the same run as "own" on noise whose edited row is the reference's, rolled."""
    x = noise(2, 45)
    plan = {"type": "shift", "reference": 0, "row": 1, "offset": 7}
    moved = gen(engine, [A, B], 45, [plan], x=x)
    rolled = x.copy()
    rolled[1] = np.roll(x[0], 7, axis=0)
    assert np.array_equal(moved, gen(engine, [A, B], 45, [{**plan, "noise": "own"}], x=rolled))
    own = gen(engine, [A, B], 45, [{**plan, "noise": "own"}], x=x)
    assert not np.array_equal(moved[1], own[1])
    assert np.array_equal(moved[0], own[0])  # the reference row is untouched either way


@pytest.mark.parametrize(
    "plan",
    [
        [{"type": "style", "reference": 0, "row": 1}],
        [{"type": "style", "reference": 0, "row": 1, "unconditional": True}],
        [{"type": "replace", "reference": 0, "row": 1}],
        [{"type": "replace", "reference": 0, "row": 1, "word": "runs", "unconditional": True}],
    ],
)
def test_style_and_replacement_touch_only_the_edited_row(engine, plan):
    x = noise(3, 40)
    base = gen(engine, [A, B, C], 40, x=x)
    ed = gen(engine, [A, B, C], 40, plan, x=x)
    assert np.array_equal(ed[0], base[0])
    assert np.array_equal(ed[2], base[2])
    assert not np.array_equal(ed[1], base[1])


ALL_EDITS = [
    {"type": "emphasize", "word": "person", "weight": 0.3, "frames": [3, 17]},
    {"type": "emphasize", "word": "forward", "weight": -0.2, "scale": 0.7, "rows": [1]},
    {"type": "erase", "word": "walks", "window": [0.4, 0.9]},
    {"type": "ground", "word": "runs", "curve": [0, 1, 1, 0, 0.5], "weight": 0.2},
    {"type": "replace", "reference": 0, "row": 1, "steps": [0, 1], "cross_steps": [0, 1], "unconditional": True},
    {"type": "shift", "reference": 0, "row": 1, "ratio": 0.37, "steps": [0, 1]},
    {"type": "shift", "reference": 1, "row": 1, "offset": -7, "frames": [5, 19], "steps": [0, 1]},
    {"type": "variations", "example": 0, "rows": [1], "chunk": 7, "steps": [0, 1], "unconditional": True},
    {"type": "style", "reference": 0, "row": 1, "steps": [0, 1]},
]


def test_every_edit_runs_at_every_length(engine):
    for frames in range(20, 197):
        out = engine.generate([A, B], frames=frames, steps=1, threads=2, seed=frames, edits=ALL_EDITS)
        assert np.isfinite(out["normalized"]).all(), frames
        assert out["joints"].shape == (2, frames, 22, 3)


def test_edits_without_guidance(engine, motionclr_module):
    # Guidance 1 runs the plain forward: no unconditional copies, the released counter reads 0.
    out = engine.generate([A, B], frames=40, steps=2, threads=2, guidance=1.0, edits=ALL_EDITS)
    assert np.isfinite(out["normalized"]).all()
    with pytest.raises(motionclr_module.Error, match="self-attention row 1"):
        engine.generate([A], frames=40, steps=1, guidance=1.0, edits={"mode": "official", "edits": [{"type": "style"}]})


@pytest.mark.parametrize("ratio", [0.5, 1 / 3, 0.77, 0.999, 1.0, -0.45, 2.3])
@pytest.mark.parametrize("frames", [20, 37, 99, 176, 196])
def test_shift_any_ratio_any_length(engine, frames, ratio):
    out = engine.generate(
        [A, B], frames=frames, steps=1, threads=2, edits=[{"type": "shift", "ratio": ratio, "steps": [0, 1]}]
    )
    assert np.isfinite(out["normalized"]).all()


def test_official_mode_runs_where_the_release_runs_and_explains_where_it_does_not(engine, motionclr_module):
    # The small model has 2 levels: 36 frames pad to 36, whose 9-frame middle layer cannot be
    # halved, the released time shift's failure case.
    plan = {"mode": "official", "edits": [{"type": "time_shift", "ratio": 0.5}]}
    engine.generate([A, B], frames=40, steps=1, threads=2, edits=plan)
    with pytest.raises(motionclr_module.Error, match="cannot reassemble"):
        engine.generate([A, B], frames=36, steps=1, threads=2, edits=plan)
    with pytest.raises(motionclr_module.Error, match="IndexError"):
        engine.generate(
            [A], frames=40, steps=1, threads=2, edits={"mode": "official", "edits": [{"type": "manipulation"}]}
        )


def test_bad_plans_raise_clear_errors(engine, motionclr_module):
    cases = [
        ([{"type": "emphasize", "word": "waves", "weight": 1}], '"waves" is not in the prompt'),
        ([{"type": "emphasize", "word": "walks", "wieght": 1}], "edits[0].wieght"),
        ([{"type": "replace"}], "needs two prompts"),
        ([{"type": "emphasize", "word": "walks", "weight": 1, "steps": [20, 30]}], "never run"),
        ("{not json", "not valid JSON"),
        ([{"type": "ground", "word": "walks"}], "curve or a frames"),
    ]
    for plan, message in cases:
        with pytest.raises(motionclr_module.Error) as info:
            engine.generate([A], frames=24, steps=2, edits=plan)
        assert message in str(info.value), (plan, str(info.value))


def test_edit_plan_normalises_and_round_trips(native):
    plan = native.edit_plan([{"type": "time_shift", "offset": 5}, {"type": "reweighting_attn", "word": "x"}])
    assert plan["mode"] == "clean"
    assert [e["type"] for e in plan["edits"]] == ["shift", "emphasize"]
    assert plan["edits"][0]["steps"] == [0, 4] and plan["edits"][0]["offset"] == 5
    assert native.edit_plan(plan) == plan
    # Clean defaults that differ from the released code's, chosen on the default model (docs/editing.md).
    erase = native.edit_plan([{"type": "erase", "word": "x"}])["edits"][0]
    assert erase["isolate"] is True and erase["scale"] == pytest.approx(0.1) and erase["weight"] == pytest.approx(-0.05)
    assert native.edit_plan([{"type": "erase", "word": "x", "isolate": False}])["edits"][0]["isolate"] is False
    ground = native.edit_plan([{"type": "ground", "word": "x", "frames": [1, 2]}])["edits"][0]
    assert (ground["inside"], ground["outside"], ground["weight"], ground["isolate"]) == (6.0, 0.0, 0.0, True)
    off = native.edit_plan({"mode": "official", "edits": [{"type": "example_based"}]})
    assert off["edits"][0] == {
        "type": "variations",
        "chunk_size": 20,
        "steps_end": 6,
        "temp_seed": 200,
        "temp_seed_bar": 15,
    }


def test_word_positions_and_alignment(engine):
    toks = engine.tokenize(A)
    walks = next(w for w in toks["words"] if w["text"] == "walks")
    assert engine.word_positions(A, "walks") == list(range(walks["token_begin"], walks["token_end"]))
    assert engine.word_positions(A, "person walks") == engine.word_positions(A, "person") + engine.word_positions(
        A, "walks"
    )
    assert engine.word_positions(A, 1) == engine.word_positions(A, "person")
    m = engine.align_words(A, B)
    assert m == token_map(engine.tokenize(A), engine.tokenize(B), None)


# ---- numerical agreement with the PyTorch reference ---------------------------------------


def token_map(ref, ed, replaced):
    """The alignment written independently with Python's difflib: edited position -> reference."""
    n = len(ed["ids"])
    m = [-1] * n
    a = [w["text"].lower() for w in ref["words"]]
    b = [w["text"].lower() for w in ed["words"]]
    for blk in difflib.SequenceMatcher(None, a, b, autojunk=False).get_matching_blocks():
        for k in range(blk.size):
            wr, we = ref["words"][blk.a + k], ed["words"][blk.b + k]
            for p in range(min(wr["token_end"] - wr["token_begin"], we["token_end"] - we["token_begin"])):
                m[we["token_begin"] + p] = wr["token_begin"] + p
    m[0] = 0
    m[ed["length"] - 1] = ref["length"] - 1
    for j in range(ed["length"], n):
        r = ref["length"] + j - ed["length"]
        m[j] = r if r < len(ref["ids"]) else -1
    for w in ed["words"]:
        if replaced and w["text"].lower() == replaced:
            for p in range(w["token_begin"], w["token_end"]):
                m[p] = -1
    return m


class Hook:
    """Reference edits on the probabilities, written from the spec, not from the native code."""

    def __init__(self, padded, cfg_rows):
        self.step = 0
        self.padded = padded
        self.rows = cfg_rows
        self.cross = []  # (row, columns, mul[canvas], add[canvas], steps)
        self.self_copy = []  # (dst, src, steps)
        self.cross_copy = []  # (dst, src, token map, steps)
        self.hidden = {}  # text encoder: {row: token positions the other tokens may not read}
        self.spread = []  # (row, columns, amount): spread emphasis of the condition tokens

    def __call__(self, kind, layer, probs, rows):
        p = probs.clone()
        tq = p.shape[2]
        s = self.padded // tq
        if kind == "cross":
            for row, cols, mul, add, steps in self.cross:
                if steps(self.step):
                    m = torch.tensor(mul, dtype=p.dtype).reshape(tq, s).mean(1)[:, None]
                    a = torch.tensor(add, dtype=p.dtype).reshape(tq, s).mean(1)[:, None]
                    p[row, :, :, cols] = p[row, :, :, cols] * m + a
            src_p = p.clone()
            for dst, src, tm, steps in self.cross_copy:
                if steps(self.step):
                    for j, k in enumerate(tm):
                        if k >= 0:
                            p[dst, :, :, j] = src_p[src, :, :, k]
        else:
            for dst, src, steps in self.self_copy:
                if steps(self.step):
                    p[dst] = probs[src]
        return p


def reference_run(model, prompts, frames, steps, x_init, hook):
    enc = MiniLMEncoder(max_tokens=model.cfg.max_tokens)
    m = model.double()
    try:
        m.set_attention_hook(hook)
        with torch.no_grad():
            feats, _ = enc.encode(prompts, hidden=hook.hidden)
            cond = m.encode_text(feats.double(), hidden=hook.hidden)  # both encoders isolate
            base = cond.clone()
            for row, cols, amount in hook.spread:
                # The other tokens move along what the word adds to them: c + a * (c - c_without).
                more = {0: sorted(set(hook.hidden.get(row, [])) | set(cols))}
                f2, _ = enc.encode([prompts[row]], hidden=more)
                without = m.encode_text(f2.double(), hidden=more)[0]
                others = [t for t in range(cond.shape[1]) if t not in cols]
                cond[row, others] += amount * (base[row, others] - without[others])
            sched = make_scheduler("dpmpp", steps)
            x = torch.from_numpy(x_init.astype(np.float64))
            for i, t in enumerate(sched.timesteps):
                hook.step = i
                tt = torch.full((len(prompts),), int(t), dtype=torch.long)
                x0 = m.forward_with_cfg(x, tt, cond, 2.5)
                x = sched.step(x0, t, x).prev_sample
    finally:
        m.set_attention_hook(None)
        model.float()
    return x.numpy()


def window(padded, begin, end, scale, weight):
    ind = np.array([max(0.0, min(f + 1.0, end) - max(float(f), begin)) for f in range(padded)])
    return list(1.0 + (scale - 1.0) * ind), list(weight * ind)


def test_emphasis_matches_the_reference(engine, small_model_file):
    _, model, _, _ = small_model_file
    frames, steps = 38, 6
    padded = 40
    x = noise(2, frames, seed=5)
    plan = [
        {"type": "emphasize", "word": "person", "weight": 0.25, "scale": 1.5, "frames": [6.5, 27], "steps": [1, 5]},
        {"type": "emphasize", "word": "quickly runs", "weight": -0.1, "rows": [1]},
        {"type": "erase", "word": "walks", "window": [0.5, 1.0]},
    ]
    out = gen(engine, [A, B], frames, plan, x=x, steps=steps)
    hook = Hook(padded, 2)
    ta, tb = engine.tokenize(A), engine.tokenize(B)
    mul, add = window(padded, 6.5, 27, 1.5, 0.25)
    for row in (0, 1):
        hook.cross.append((row, engine.word_positions([A, B][row], "person"), mul, add, lambda i: 1 <= i < 5))
    hook.cross.append((1, engine.word_positions(B, "quickly runs"), [1.0] * padded, [-0.1] * padded, lambda i: True))
    mul, add = window(padded, 0.5 * frames, 1.0 * frames, 0.1, -0.05)  # a fraction window ends at the clip
    hook.cross.append((0, engine.word_positions(A, "walks"), mul, add, lambda i: True))
    hook.hidden = {0: engine.word_positions(A, "walks")}  # the erase isolates its word by default
    assert ta["words"] and tb["words"]
    ref = reference_run(model, [A, B], frames, steps, x, hook)
    err = nmse(out, ref)
    print(f"emphasis vs reference: nmse {err:.3e}")
    assert err <= 1e-8
    assert nmse(gen(engine, [A, B], frames, x=x, steps=steps), ref) > 1e-6  # the edit did something


def test_spread_emphasis_matches_the_reference(engine, small_model_file):
    # A whole-take emphasis by scale also moves the other tokens along the word's share of them
    # (spread "auto"); with "spread": false it is the column scale alone. Both match the reference.
    _, model, _, _ = small_model_file
    frames, steps, padded = 32, 4, 32
    x = noise(2, frames, seed=9)
    outs = {}
    for spread in ("auto", False):
        plan = [
            {"type": "emphasize", "word": "walks", "scale": 1.7, "rows": [0], "spread": spread},
            {"type": "emphasize", "word": "quickly runs", "scale": 0.4, "rows": [1], "spread": spread},
        ]
        out = gen(engine, [A, B], frames, plan, x=x, steps=steps)
        hook = Hook(padded, 2)
        for row, prompt, word, scale in ((0, A, "walks", 1.7), (1, B, "quickly runs", 0.4)):
            cols = engine.word_positions(prompt, word)
            hook.cross.append((row, cols, [scale] * padded, [0.0] * padded, lambda i: True))
            if spread == "auto":
                hook.spread.append((row, cols, scale - 1.0))
        err = nmse(out, reference_run(model, [A, B], frames, steps, x, hook))
        print(f"spread {spread}: nmse {err:.3e}")
        assert err <= 1e-8, spread
        outs[spread] = out
    assert nmse(outs["auto"], outs[False]) > 1e-6  # the spread did something
    # Spread acts on the whole take: asking for it with a window is an error, naming the knob.
    with pytest.raises(Exception, match="spread acts on the whole take"):
        gen(
            engine,
            [A, B],
            frames,
            [{"type": "emphasize", "word": "walks", "scale": 2, "frames": [0, 9], "spread": True}],
        )
    # Anchored to another row, a windowed emphasis spreads too ("auto" is "true" there): outside
    # its frames the row follows the anchor, so the row-wide text change shows only inside them.
    anchored = [{"type": "emphasize", "word": "walks", "scale": 2.0, "frames": [16, 32], "anchor": 0, "rows": [1]}]
    auto = gen(engine, [A, A], frames, anchored, x=x)
    assert np.array_equal(auto, gen(engine, [A, A], frames, [{**anchored[0], "spread": True}], x=x))
    assert nmse(auto, gen(engine, [A, A], frames, [{**anchored[0], "spread": False}], x=x)) > 1e-6
    # Over a window, "auto" scales only the columns.
    windowed = [{"type": "emphasize", "word": "walks", "scale": 2.0, "frames": [0, 16]}]
    off = [{**windowed[0], "spread": False}]
    assert np.array_equal(gen(engine, [A, B], frames, windowed, x=x), gen(engine, [A, B], frames, off, x=x))


def test_isolating_erase_changes_only_the_text_of_its_row(engine, small_model_file):
    # isolate (the default) also masks the word's keys in the text encoder; isolate false is the
    # column reweight alone. Both match the reference, and the other row is untouched.
    _, model, _, _ = small_model_file
    frames, steps, padded = 32, 4, 32
    x = noise(2, frames, seed=8)
    results = {}
    for isolate in (True, False):
        plan = [{"type": "erase", "word": "walks", "frames": [8, 24], "rows": [0], "isolate": isolate}]
        out = gen(engine, [A, B], frames, plan, x=x, steps=steps)
        hook = Hook(padded, 2)
        mul, add = window(padded, 8, 24, 0.1, -0.05)
        hook.cross.append((0, engine.word_positions(A, "walks"), mul, add, lambda i: True))
        hook.hidden = {0: engine.word_positions(A, "walks")} if isolate else {}
        assert nmse(out, reference_run(model, [A, B], frames, steps, x, hook)) <= 1e-8, isolate
        results[isolate] = out
    assert np.array_equal(results[True][1], results[False][1])
    assert not np.array_equal(results[True][0], results[False][0])


@pytest.mark.parametrize("unconditional", [False, True])
def test_replacement_matches_the_reference(engine, small_model_file, unconditional):
    _, model, _, _ = small_model_file
    frames, steps = 40, 6
    x = noise(2, frames, seed=6)
    plan = [
        {
            "type": "replace",
            "reference": 0,
            "row": 1,
            "word": "runs",
            "steps": [0, 3],
            "cross_steps": [0, 2],
            "unconditional": unconditional,
        }
    ]
    out = gen(engine, [A, B], frames, plan, x=x, steps=steps)
    hook = Hook(40, 2)
    hook.self_copy.append((1, 0, lambda i: i < 3))
    if unconditional:
        hook.self_copy.append((3, 2, lambda i: i < 3))
    tm = token_map(engine.tokenize(A), engine.tokenize(B), "runs")
    assert tm.count(-1) >= 2  # "quickly" is unmatched and "runs" is the replaced word
    hook.cross_copy.append((1, 0, tm, lambda i: i < 2))
    ref = reference_run(model, [A, B], frames, steps, x, hook)
    err = nmse(out, ref)
    print(f"replacement vs reference: nmse {err:.3e}")
    assert err <= 1e-8


def test_official_reweighting_and_replacement_match_the_reference(engine, small_model_file):
    """The released semantics: 1-based counter wrapping every 10 calls, +1/+2 token offsets, row 1."""
    _, model, _, _ = small_model_file
    frames, steps = 40, 12
    x = noise(2, frames, seed=7)
    plan = {
        "mode": "official",
        "edits": [
            {"type": "reweighting_attn", "idx": 2, "weight": 0.2},
            {"type": "manipulation", "word_idx": 3, "steps_end": 2, "steps_end_crossattn": 1},
            {"type": "erasing_motion", "idx": 4, "weight": 0.3},
        ],
    }
    out = gen(engine, [A, A], frames, plan, x=x, steps=steps)
    ones, zeros = [1.0] * 40, [0.0] * 40
    hook = Hook(40, 2)
    hook.cross.append((0, [1, 2], ones, [0.2] * 40, lambda i: True))  # the app's idxs = [0, idx]
    hook.cross.append((1, [3, 4], ones, [0.2] * 40, lambda i: True))
    # Erasing at int(T*0.5)..int(T*1.0) of each layer's length T (40, 20, 10): always the canvas
    # frames 20..39, so a canvas mask expresses it here.
    mul = [0.3 if f >= 20 else 1.0 for f in range(40)]
    hook.cross.append((1, [4, 5], mul, zeros, lambda i: True))
    step = lambda i: i % 10 + 1  # noqa: E731
    hook.self_copy.append((1, 0, lambda i: step(i) <= 2))
    tm = list(range(32))
    tm[1 + 3] = -1
    hook.cross_copy.append((1, 0, tm, lambda i: step(i) <= 1))
    ref = reference_run(model, [A, A], frames, steps, x, hook)
    err = nmse(out, ref)
    print(f"official vs reference: nmse {err:.3e}")
    assert err <= 1e-8


# ---- understanding -----------------------------------------------------------------------


def test_action_counting_and_alignment_bindings(engine, native):
    t = np.arange(100)
    for reps in (2, 3, 5):
        m = 0.5 + 0.5 * np.cos(2 * np.pi * reps * (t[:, None] - t[None, :]) / 100)
        r = native.count_actions(m.astype(np.float32), sigma=1.0, downsample=2)
        assert r["rounded"] == reps, r["count"]
        assert r["processed"].shape == (50, 50)

    out = engine.generate(A, frames=40, steps=2, threads=2, capture_attention=True, capture_layers=[0])
    cross = next(a for a in out["attention"] if a["kind"] == "cross" and a["step"] == 1)
    cols = engine.word_positions(A, "walks")
    curve = native.word_attention_curve(cross["map"], cols, 40, padded_frames=40)
    assert curve.shape == (40,)
    np.testing.assert_allclose(curve, cross["map"][:, cols].sum(1), rtol=1e-6)
    act = native.motion_activity(out["joints"][0], kind="root")
    energy = native.motion_activity(out["joints"][0], kind="energy")
    assert act.shape == energy.shape == (40,)
    res = native.alignment_iou(curve, act)
    assert 0.0 <= res["iou"] <= 1.0
    assert len(res["word_active"]) == 40 and any(res["word_active"])
    assert native.alignment_iou(curve, curve)["iou"] == 1.0
    selfmap = next(a for a in out["attention"] if a["kind"] == "self")["map"]
    assert native.count_actions(selfmap)["count"] >= 0


# ---- CLI ---------------------------------------------------------------------------------


def test_cli_edit_json_and_emphasize(engine, motionclr_module, small_model_file, tmp_path):
    cli = pathlib.Path(motionclr_module.__file__).resolve().parents[2] / "bin" / "motionclr"
    if not cli.exists():
        pytest.skip(f"no CLI next to the module ({cli})")
    plan = [{"type": "replace", "reference": 0, "row": 1}]
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    out = tmp_path / "m.npy"
    cmd = [
        str(cli),
        "generate",
        "--model",
        str(small_model_file[0]),
        "--prompt",
        A,
        "--prompt",
        B,
        "--frames",
        "32",
        "--steps",
        "3",
        "--seed",
        "4",
        "--threads",
        "2",
        "--out",
        str(out),
        "--edit-json",
        str(tmp_path / "plan.json"),
        "--emphasize",
        "person=0.3",
    ]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    want = engine.generate(
        [A, B],
        frames=32,
        steps=3,
        seed=4,
        threads=2,
        edits=plan + [{"type": "emphasize", "word": "person", "weight": 0.3}],
    )["joints"]
    for r in range(2):
        np.testing.assert_array_equal(np.load(tmp_path / f"m_{r}.npy").reshape(32, 22, 3), want[r])
    bad = subprocess.run(cmd[:-2] + ["--emphasize", "person"], capture_output=True, text=True)
    assert bad.returncode == 2 and "WORD=WEIGHT" in bad.stderr


# ---- a real motion as the reference row -----------------------------------------------------


def real_motion(engine, frames):
    """A motion from the engine itself, standing in for an artist's clip (any valid features work)."""
    out = engine.generate(C, frames=frames, seed=5, steps=3, threads=2)
    return out["features"][0], out["joints"][0]


@pytest.mark.parametrize("sampler", ["ddim", "dpmpp", "dpmpp-sde"])
def test_reference_motion_row_returns_the_motion_and_leaves_other_rows_alone(engine, sampler):
    frames = 40
    feats, _ = real_motion(engine, frames)
    alone = engine.generate(A, frames=frames, seed=3, steps=4, sampler=sampler, threads=2)["normalized"][0]
    out = engine.generate([A, "a person moves"], frames=frames, seed=3, steps=4, sampler=sampler, threads=2,
                          reference_motions={1: feats})  # fmt: skip
    np.testing.assert_allclose(out["features"][1], feats, rtol=1e-5)
    # Rows are independent without edits: row 0 is exactly the generation it would be alone (the
    # stochastic sampler draws its per-step noise over the whole batch, so only for the others).
    if sampler != "dpmpp-sde":
        assert np.array_equal(out["normalized"][0], alone)
    assert np.isfinite(out["normalized"]).all()


def test_style_from_a_reference_motion_changes_only_the_edited_row(engine):
    frames = 40
    feats, joints = real_motion(engine, frames)
    plain = engine.generate(["a person moves", A], frames=frames, seed=3, steps=4, threads=2,
                            reference_motions={0: feats})["normalized"]  # fmt: skip
    styled = engine.generate(["a person moves", A], frames=frames, seed=3, steps=4, threads=2,
                             reference_motions={0: feats}, edits={"type": "style", "reference": 0, "row": 1})  # fmt: skip
    assert np.array_equal(styled["normalized"][0], plain[0])  # the clip row is the clip
    assert not np.allclose(styled["normalized"][1], plain[1], rtol=1e-3)  # the clip's queries steer row 1


def test_reference_motion_given_as_joints_is_converted_by_the_engine(engine, motionclr_module):
    frames = 40
    _, joints = real_motion(engine, frames)
    out = engine.generate(["a person moves"], frames=frames, seed=3, steps=2, threads=2, reference_motions={0: joints})
    expected = motionclr_module.joints_to_features(joints)  # one frame less; the last one repeats
    expected = np.concatenate([expected, expected[-1:]], axis=0)
    np.testing.assert_allclose(out["features"][0], expected, rtol=1e-5, atol=1e-5)


def test_bad_reference_motions_are_rejected(engine, motionclr_module):
    feats, _ = real_motion(engine, 40)
    with pytest.raises(motionclr_module.Error, match="only 1 prompts"):
        engine.generate(A, frames=40, reference_motions={3: feats})
    with pytest.raises(motionclr_module.Error, match=r"shape \[39, 263\]"):
        engine.generate(A, frames=40, reference_motions={0: feats[:39]})
    with pytest.raises(motionclr_module.Error, match="frames of joints"):
        engine.generate(A, frames=40, reference_motions={0: np.zeros((10, 22, 3), np.float32)})
    bad = feats.copy()
    bad[3, 5] = np.nan
    with pytest.raises(motionclr_module.Error, match="NaN"):
        engine.generate(A, frames=40, reference_motions={0: bad})
