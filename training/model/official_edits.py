"""Reference attention edits for the PyTorch model, written from the specifications.

Two sets of semantics, each written from its document and not from the native engine:

- the released MotionCLR code (shared docs/motionclr-spec.md section 5, "official" mode): the
  six released settings `reweighting_attn`, `erasing_motion`, `manipulation`, `time_shift`,
  `example_based` and `style_tranfer`, with their YAML defaults, the 1-based step counter that
  wraps every 10 guided calls, positional rows (row 1 is written from row 0) and the order inside
  the attention modules;
- the clean q/k/v edits of docs/editing.md: `style`, `shift` and `variations`.

`ReferenceEdits` turns a plan (the same JSON shape the engine takes) into the two hooks of
`training.model.motionclr.MotionCLR` (`set_qkv_hook`, `set_attention_hook`). The caller sets
`iteration` before each denoising call.

The one thing the documents leave to the implementation is the example-based shuffle: the
released code uses `torch.randperm`, the project documents Fisher-Yates on its own generator
(xoshiro256** seeded through splitmix64, native/src/diffusion/rng.h). `ProjectRng` is a port of
that generator, so the reference draws the same permutations as the engine.
"""

from __future__ import annotations

import math

import numpy as np
import torch

MASK64 = (1 << 64) - 1

# Released YAML defaults (spec section 5) and clean defaults (docs/editing.md), per edit type.
OFFICIAL_DEFAULTS = {
    "reweighting_attn": {"weight": 0.0, "idx": -1},
    "erasing_motion": {"weight": 0.1, "idx": -1, "time_start": 0.5, "time_end": 1.0},
    "manipulation": {"word_idx": 3, "steps_end": 3, "steps_end_crossattn": 3},
    "time_shift": {"ratio": 0.5, "steps_end": 4},
    "example_based": {"chunk_size": 20, "steps_end": 6, "temp_seed": 200, "temp_seed_bar": 15},
    "style_tranfer": {"steps_end": 5},
}
CLEAN_DEFAULTS = {
    "style": {"reference": 0, "steps": [0, 5], "unconditional": False},
    "shift": {"reference": 0, "steps": [0, 4], "ratio": 0.5, "unconditional": False, "cross": True},
    "variations": {
        "example": 0,
        "steps": [5, 6],
        "chunk": 20,
        "chunk_unit": "layer",
        "seed": 200,
        "seed_stride": 15,
        "unconditional": False,
    },
}
# Names the engine accepts for the same edits (docs/editing.md "Common knobs").
OFFICIAL_ALIASES = {
    "emphasize": "reweighting_attn",
    "erase": "erasing_motion",
    "replace": "manipulation",
    "shift": "time_shift",
    "variations": "example_based",
    "style": "style_tranfer",
}
CLEAN_ALIASES = {"time_shift": "shift", "example_based": "variations", "style_tranfer": "style"}


# ---- the project's generator ------------------------------------------------------------------


class ProjectRng:
    """xoshiro256** seeded through splitmix64, with Box-Muller normals (native diffusion/rng.h)."""

    def __init__(self, seed: int):
        x = seed & MASK64
        self.s = []
        for _ in range(4):
            x = (x + 0x9E3779B97F4A7C15) & MASK64
            z = x
            z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
            z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
            self.s.append(z ^ (z >> 31))
        self.spare = None

    @staticmethod
    def _rotl(x: int, k: int) -> int:
        return ((x << k) | (x >> (64 - k))) & MASK64

    def next_u64(self) -> int:
        s = self.s
        result = (self._rotl((s[1] * 5) & MASK64, 7) * 9) & MASK64
        t = (s[1] << 17) & MASK64
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = self._rotl(s[3], 45)
        return result

    def uniform(self) -> float:
        return (self.next_u64() >> 11) * (1.0 / 9007199254740992.0)

    def normal(self) -> float:
        if self.spare is not None:
            v, self.spare = self.spare, None
            return v
        u1 = 1.0 - self.uniform()
        u2 = self.uniform()
        r = math.sqrt(-2.0 * math.log(u1))
        a = 2.0 * math.pi * u2
        self.spare = r * math.sin(a)
        return r * math.cos(a)

    def normals(self, n: int) -> list:
        return [self.normal() for _ in range(n)]


def shuffled(n: int, seed: int) -> list:
    """Fisher-Yates (from the last position down, j uniform by modulo) on ProjectRng(seed)."""
    order = list(range(n))
    rng = ProjectRng(seed)
    for i in range(n - 1, 0, -1):
        j = rng.next_u64() % (i + 1)
        order[i], order[j] = order[j], order[i]
    return order


def chunk_shuffle(x: torch.Tensor, chunk: int, seed: int) -> torch.Tensor:
    """x [T, C] cut into chunks of `chunk` frames along time (the last may be shorter, as torch.split
    leaves it), the chunks reordered by `shuffled`."""
    pieces = list(torch.split(x, chunk, dim=0))
    return torch.cat([pieces[o] for o in shuffled(len(pieces), seed)], dim=0)


# ---- small helpers ----------------------------------------------------------------------------


def round_half_away(x: float) -> int:
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


def released_time_shift(x: torch.Tensor, ratio: float) -> torch.Tensor:
    """[last p2 frames, first p1 frames] of x [T, C], p1 = floor(T*ratio), p2 = floor(T*(1-ratio)).

    Where the released assignment fails (the pieces do not add up to T, or p2 == 0 where x[-0:] is
    all of x) this raises, as the released code does."""
    t = x.shape[0]
    p1 = math.floor(t * ratio)
    p2 = math.floor(t * (1 - ratio))
    last = x[-p2:] if p2 != 0 else x  # Python slicing: x[-0:] is the whole tensor
    out = torch.cat([last, x[:p1]], dim=0)
    if out.shape[0] != t:
        raise ValueError(f"time_shift: ratio {ratio} cannot reassemble a layer of {t} frames ({out.shape[0]})")
    return out


def steps_range(value, default):
    """Clean `steps`: [begin, end) with end None = open, a single integer i = [i, i+1)."""
    v = default if value is None else value
    if isinstance(v, int):
        return v, v + 1
    return v[0], (math.inf if v[1] is None else v[1])


def in_range(r, i) -> bool:
    return r[0] <= i < r[1]


class ReferenceEdits:
    """A plan as two hooks for the PyTorch model.

    prompts: B; frames: the clip length; padded: the canvas; cfg: whether the forward has the
    unconditional copies (guidance != 1); max_tokens: the text positions seen by cross-attention.
    Rows in the hooks are positions in the layer's tensors: under guidance the self-attention rows
    are all 2B batch rows in order, the cross-attention rows the B conditional ones.
    """

    def __init__(self, plan, prompts: int, frames: int, padded: int, cfg: bool = True, max_tokens: int = 32):
        if isinstance(plan, list):
            plan = {"mode": "clean", "edits": plan}
        self.mode = plan.get("mode", "clean")
        self.b, self.frames, self.padded, self.cfg, self.max_tokens = prompts, frames, padded, cfg, max_tokens
        self.iteration = 0
        self.edits = [self._complete(dict(e)) for e in plan["edits"]]

    def _complete(self, e: dict) -> dict:
        if self.mode == "official":
            e["type"] = OFFICIAL_ALIASES.get(e["type"], e["type"])
            if e["type"] not in OFFICIAL_DEFAULTS:
                raise ValueError(f"official mode has no {e['type']!r}")
            return {**OFFICIAL_DEFAULTS[e["type"]], **e}
        e["type"] = CLEAN_ALIASES.get(e["type"], e["type"])
        if e["type"] not in CLEAN_DEFAULTS:
            raise NotImplementedError(f"clean {e['type']!r} is covered by tests/python/test_edits.py's hook")
        out = {**CLEAN_DEFAULTS[e["type"]], **e}
        if "row" in out:
            out["rows"] = [out.pop("row")]
        return out

    # -- the released step counter: 1-based over guided calls, wrapping every 10; 0 unguided ----
    @property
    def counter(self) -> int:
        return self.iteration % 10 + 1 if self.cfg else 0

    # -- q/k/v: style, then variations, then shift (each type in list order) --------------------
    def qkv_hook(self, kind, layer, q, k, v, rows):
        if kind == "cross":
            return self._shift_cross_queries(layer, q, k, v, rows)
        if kind != "self":
            return None
        q, k, v = q.clone(), k.clone(), v.clone()
        order = ("style_tranfer", "example_based", "time_shift", "style", "variations", "shift")
        for typ in order:
            for e in self.edits:
                if e["type"] == typ:
                    getattr(self, "_" + typ)(e, layer, q, k, v)
        return q, k, v

    def _style_tranfer(self, e, layer, q, k, v):
        if q.shape[0] > 1 and self.counter <= e["steps_end"]:
            q[1] = q[0]

    def _example_based(self, e, layer, q, k, v):
        if self.counter != e["steps_end"]:
            return
        example = q[0].clone()
        for r in range(1, q.shape[0]):  # every other row, the unconditional half included
            q[r] = chunk_shuffle(example, e["chunk_size"], e["temp_seed"] + (r - 1) * e["temp_seed_bar"])

    def _time_shift(self, e, layer, q, k, v):
        if q.shape[0] > 1 and self.counter <= e["steps_end"]:
            for x in (q, k, v):
                x[1] = released_time_shift(x[0], e["ratio"])

    def _pairs(self, e, ref_key="reference", default_rows=None):
        ref = e[ref_key]
        rows = e.get("rows") or default_rows or [0 if ref == 1 else 1]
        pairs = [(r, ref, n) for n, r in enumerate(rows)]
        if e["unconditional"] and self.cfg:
            pairs += [(self.b + r, self.b + ref, n) for n, r in enumerate(rows)]
        return pairs

    def _clean_open(self, e, layer) -> bool:
        layers = e.get("layers") or [0, None]
        top = math.inf if layers[1] is None else layers[1]
        return in_range(steps_range(e.get("steps"), None), self.iteration) and layers[0] <= layer < top

    def _style(self, e, layer, q, k, v):
        if self._clean_open(e, layer):
            for dst, src, _ in self._pairs(e):
                q[dst] = q[src]

    def _variations(self, e, layer, q, k, v):
        if not self._clean_open(e, layer):
            return
        t = q.shape[1]
        chunk = e["chunk"]
        if e["chunk_unit"] == "clip":  # clip frames, scaled to this layer's resolution
            chunk = max(1, round_half_away(chunk * t / self.padded))
        others = [p for p in range(self.b) if p != e["example"]]
        for dst, src, n in self._pairs(e, "example", others):
            q[dst] = chunk_shuffle(q[src].clone(), chunk, e["seed"] + n * e["seed_stride"])

    def initial_noise(self, x: np.ndarray) -> np.ndarray:
        """x_T [B, frames, feats] after the clean shifts' noise moves: each edited (conditional) row
        starts from its reference's noise, moved by the shift's permutation at clip resolution."""
        x = np.array(x, copy=True)
        for e in self.edits:
            if e["type"] != "shift" or e.get("noise", "moved") != "moved":
                continue
            begin, end = steps_range(e.get("steps"), None)
            layers = e.get("layers") or [0, None]
            if begin >= end or (layers[1] is not None and layers[0] >= layers[1]):
                continue  # an empty range binds nothing
            perm = self.shift_permutation(e, self.frames, canvas=self.frames)
            for dst, src, _ in self._pairs(e):
                if dst < self.b and not (dst == src and perm == list(range(self.frames))):
                    x[dst] = x[src].copy()[perm]
        return x

    def shift_permutation(self, e, t: int, canvas: int | None = None) -> list:
        """perm[i]: the reference frame that edited frame i reads, at a layer of t frames of a
        canvas (default: the padded canvas; the noise move uses the clip itself)."""
        canvas = self.padded if canvas is None else canvas
        offset = e["offset"] if "offset" in e else e["ratio"] * self.frames  # clip frames, + = later
        scale = t / canvas
        k = round_half_away(offset * scale)
        if "frames" not in e and "window" not in e:
            return [(i - k) % t for i in range(t)]
        if "window" in e:
            begin, end = e["window"][0] * self.frames, e["window"][1] * self.frames
        else:
            begin, end = e["frames"][0], (canvas if e["frames"][1] is None else e["frames"][1])
        # The segment moves by the offset and what it lands on slides into its place: a rotation
        # of the span covering both, clamped to the canvas.
        lo = min(max(min(begin, begin + offset), 0.0), canvas)
        hi = min(max(max(end, end + offset), 0.0), canvas)
        lo_t = min(max(round_half_away(lo * scale), 0), t)
        hi_t = min(max(round_half_away(hi * scale), 0), t)
        n = hi_t - lo_t
        perm = list(range(t))
        for i in range(lo_t, hi_t):
            perm[i] = lo_t + (i - lo_t - k) % n
        return perm

    def _shift(self, e, layer, q, k, v):
        if not self._clean_open(e, layer):
            return
        perm = torch.tensor(self.shift_permutation(e, q.shape[1]))
        for dst, src, _ in self._pairs(e):
            for x in (q, k, v):
                x[dst] = x[src].clone()[perm]

    def _shift_cross_queries(self, layer, q, k, v, rows):
        """Clean shift with "cross": the edited row's cross-attention queries are the reference's,
        moved like its self-attention. Cross-attention runs on the conditional rows only: q[i] is
        batch row rows[i], and prompt p's conditional row is batch row p."""
        shifts = [e for e in self.edits if e["type"] == "shift" and e.get("cross")]
        shifts = [e for e in shifts if self.mode == "clean" and self._clean_open(e, layer)]
        if not shifts:
            return None
        q = q.clone()
        where = {int(r): i for i, r in enumerate(rows.tolist())}
        for e in shifts:
            perm = torch.tensor(self.shift_permutation(e, q.shape[1]))
            for dst, src, _ in self._pairs(e):
                if dst in where and src in where:
                    q[where[dst]] = q[where[src]].clone()[perm]
        return q, k, v

    # -- probabilities: released reweighting, erasing and manipulation ---------------------------
    def probs_hook(self, kind, layer, probs, rows):
        if self.mode != "official":
            return None
        p = probs.clone()  # [rows, H, Tq, Tk]
        if kind == "cross":
            for typ in ("reweighting_attn", "erasing_motion"):
                for e in self.edits:
                    if e["type"] == typ:
                        getattr(self, "_" + typ)(e, p)
        for e in self.edits:
            if e["type"] == "manipulation":
                self._manipulation(e, kind, p)
        return p

    def _reweighting_attn(self, e, p):
        idx = e["idx"]
        if isinstance(idx, int) and idx == -1:
            raise ValueError("reweighting_attn idx -1 reads assets/reweighting_idx.txt: give a list")
        idxs = idx if isinstance(idx, list) else [0, idx]  # the app's [0, idx]
        for i, ix in enumerate(idxs[: p.shape[0]]):
            p[i, :, :, 1 + ix] += e["weight"]
            p[i, :, :, 2 + ix] += e["weight"]

    def _erasing_motion(self, e, p):
        if abs(e["weight"]) <= 0.01:
            return
        t = p.shape[2]
        a, b = int(t * e["time_start"]), int(t * e["time_end"])
        p[1, :, a:b, e["idx"]] *= e["weight"]  # no [CLS] offset; -1 is the last position
        p[1, :, a:b, e["idx"] + 1] *= e["weight"]

    def _manipulation(self, e, kind, p):
        if kind == "self" and self.counter <= e["steps_end"]:
            p[1] = p[0]
        if kind == "cross" and self.counter <= e["steps_end_crossattn"]:
            keep = p[1, :, :, 1 + e["word_idx"]].clone()
            p[1] = p[0]
            p[1, :, :, 1 + e["word_idx"]] = keep
