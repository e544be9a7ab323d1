"""What each attention edit does to the motions of a trained model, measured.

    PYTHONPATH=build/python python -m training.eval.edit_effects --model models/motionclr-default.safetensors

The invariants of the edits (weight 0 is the baseline bit for bit, ...) are tested on a random
model elsewhere; this module measures their *visible* effects on a trained one, over several
prompts and seeds, with the physical quantities an animator would look at:

- emphasis: motion energy (mean squared speed relative to the pelvis) of the joints that perform
  the emphasised action, over the paper's weight range -0.5..+0.5;
- erasing: that energy inside the erased window, and how far the motion outside it moves;
- replacement: the evaluator's text-motion retrieval (the edited motion matches the new words
  better than the old) and the overlap of the active time ranges of reference and edit;
- shifting: the lag (circular cross-correlation of activity) against the requested offset;
- variations: diversity among them, and closeness to their example versus motions of other prompts;
- grounding: the overlap of the action's active frames with the user's temporal mask.

An action's "active frames" are the frames whose activity is at least 65 % of its maximum (the
threshold of the paper's alignment metric). tests/python/test_edit_effects.py asserts the margins;
docs/editing.md reports the numbers.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

RIGHT_ARM = (17, 19, 21)  # shoulder, elbow, wrist
LEFT_ARM = (16, 18, 20)
ARMS = RIGHT_ARM + LEFT_ARM
LEGS = (4, 5, 7, 8, 10, 11)  # knees, ankles, feet
ALL = tuple(range(1, 22))

EMPHASIS_CASES = [
    ("a person waves the right hand", "waves", RIGHT_ARM),
    ("a person raises both hands", "raises", ARMS),
    ("a person kicks", "kicks", LEGS),
    ("a person punches", "punches", ARMS),
]
ERASE_CASES = [("a person kicks", "kicks", LEGS), ("a person raises both hands", "raises", ARMS)]
REPLACE_CASES = [
    ("a person walks forward", "a person runs forward", "runs", LEGS),
    ("a person raises the right hand", "a person waves the right hand", "waves", RIGHT_ARM),
    ("a person kicks", "a person punches", "punches", ALL),
]
SHIFT_CASES = [("a person kicks", ALL), ("a person raises both hands", ALL), ("a person bows", ALL)]
VARIATION_CASES = ["a person kicks", "a person waves the right hand", "a person dances"]
OTHER_PROMPTS = ["a person walks forward", "a person bows", "a person raises both hands", "a person punches"]
GROUND_CASES = [("a person kicks", "kicks", LEGS), ("a person raises both hands", "raises", ARMS)]


POP_FRAMES = 5


def _smooth(x: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return np.convolve(np.pad(x, r, mode="edge"), k / k.sum(), "valid")


def activity(joints: np.ndarray, group=ALL) -> np.ndarray:
    """Per-frame speed (m/frame) of the group's joints relative to the pelvis, summed, smoothed."""
    local = joints[:, list(group)] - joints[:, :1]
    return _smooth(np.linalg.norm(np.gradient(local, axis=0), axis=-1).sum(-1))


def energy(joints: np.ndarray, group=ALL, frames: slice = slice(None)) -> float:
    local = joints[:, list(group)] - joints[:, :1]
    v = np.diff(local, axis=0)[frames]
    return float((v**2).sum(-1).mean())


def active(curve: np.ndarray, threshold: float = 0.65) -> np.ndarray:
    return curve >= threshold * curve.max()


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def circular_lag(a: np.ndarray, b: np.ndarray) -> int:
    """The shift k (in (-T/2, T/2]) that best maps a onto b: b[t] ~ a[t - k]."""
    a, b = a - a.mean(), b - b.mean()
    scores = [float(np.dot(np.roll(a, k), b)) for k in range(len(a))]
    k = int(np.argmax(scores))
    return k - len(a) if k > len(a) // 2 else k


class EditEffects:
    def __init__(self, engine, evaluator=None, seeds=(1, 2, 3), frames: int = 120, threads: int = 2):
        self.engine, self.evaluator = engine, evaluator
        self.seeds, self.frames, self.threads = tuple(seeds), frames, threads

    def gen(self, prompts, seed: int, edits=None, **kw) -> dict:
        return self.engine.generate(prompts, frames=self.frames, seed=seed, threads=self.threads, edits=edits, **kw)

    # -- each edit --------------------------------------------------------------------------------
    def emphasis(self, prompt, word, group, weights=(-0.5, -0.25, 0.0, 0.25, 0.5), knob="weight") -> dict:
        """knob "weight": p + w (the released additive form); "scale": p * (1 + 2w) on the same range."""
        table = []
        for seed in self.seeds:
            row = []
            for w in weights:
                edit = {"type": "emphasize", "word": word}
                edit[knob] = w if knob == "weight" else 1.0 + 2.0 * w
                row.append(energy(self.gen(prompt, seed, [edit])["joints"][0], group))
            table.append(row)
        e = np.array(table)
        increasing = [bool(np.all(np.diff(r) > 0)) for r in e]
        return {"prompt": prompt, "word": word, "knob": knob, "weights": list(weights), "energy": e.tolist(),
                "monotonic": float(np.mean(increasing)), "ratio_max_min": float(np.mean(e[:, -1] / e[:, 0]))}  # fmt: skip

    def erase(self, prompt, word, group, window=(0.5, 1.0), anchored=True) -> dict:
        """Anchored (what the add-on runs for part of a take): [prompt, prompt] with the erase on row 1
        following row 0 outside the window; otherwise the erase regenerates the whole take."""
        a, b = int(window[0] * self.frames), int(window[1] * self.frames)
        inside, outside_m = [], []
        edit = {"type": "erase", "word": word, "window": list(window)}
        for seed in self.seeds:
            if anchored:
                j = self.gen([prompt, prompt], seed, [{**edit, "anchor": 0, "rows": [1]}])["joints"]
                base, erased = j[0], j[1]
            else:
                base = self.gen(prompt, seed)["joints"][0]
                erased = self.gen(prompt, seed, [edit])["joints"][0]
            inside.append(energy(erased, group, slice(a, b)) / energy(base, group, slice(a, b)))
            outside = slice(0, a)
            outside_m.append(float(np.linalg.norm(erased[outside] - base[outside], axis=-1).mean()))
        return {"prompt": prompt, "word": word, "window": list(window), "anchored": anchored,
                "energy_ratio_inside": inside, "mean_joint_change_outside_m": outside_m}  # fmt: skip

    def replace(self, reference, edited, word, group) -> dict:
        ious, wins, margins = [], [], []
        text = self.evaluator.embed_texts([reference, edited]) if self.evaluator else None
        for seed in self.seeds:
            out = self.gen([reference, edited], seed, [{"type": "replace", "reference": 0, "row": 1, "word": word}])
            j = out["joints"]
            ious.append(iou(active(activity(j[0], group)), active(activity(j[1], group))))
            if text is not None:
                m = self.evaluator.embed_motions([out["features"][1]])[0]
                d_ref, d_new = np.linalg.norm(text[0] - m), np.linalg.norm(text[1] - m)
                wins.append(bool(d_new < d_ref))
                margins.append(float(d_ref - d_new))
        return {"reference": reference, "edited": edited, "word": word, "active_iou": ious,
                "retrieves_new_words": wins, "distance_margin": margins}  # fmt: skip

    def shift(self, prompt, group, ratio=0.25, steps=(0, 4)) -> dict:
        lags, wanted = [], None
        for seed in self.seeds:
            out = self.gen([prompt, prompt], seed, [{"type": "shift", "reference": 0, "row": 1, "ratio": ratio,
                                                     "steps": list(steps)}])  # fmt: skip
            j = out["joints"]
            # Frames from POP_FRAMES on: the default model's first-frame pop (docs/training.md) stays
            # at frame 0 whatever the content does and would dominate the correlation.
            a0, a1 = activity(j[0], group)[POP_FRAMES:], activity(j[1], group)[POP_FRAMES:]
            lags.append(circular_lag(a0, a1))
            wanted = int(round(ratio * self.frames))
        return {"prompt": prompt, "ratio": ratio, "steps": list(steps), "wanted_lag": wanted, "lags": lags,
                "errors_of_length": [abs(x - wanted) / self.frames for x in lags]}  # fmt: skip

    def variations(self, prompt, count=4) -> dict:
        diversity, closer = [], []
        for seed in self.seeds:
            out = self.gen([prompt] * (count + 1), seed, [{"type": "variations", "example": 0}])
            j = out["joints"]
            var = j[1:]
            pair = [float(np.linalg.norm(var[a] - var[b], axis=-1).mean()) for a in range(count) for b in range(a)]
            diversity.append(float(np.mean(pair)))
            if self.evaluator is not None:
                others = [self.gen(p, seed)["features"][0] for p in OTHER_PROMPTS if p != prompt]
                emb = self.evaluator.embed_motions(list(out["features"]) + others)
                example, vs, os_ = emb[0], emb[1 : count + 1], emb[count + 1 :]
                nearest_other = min(np.linalg.norm(o - example) for o in os_)
                closer.append(float(np.mean([np.linalg.norm(v - example) < nearest_other for v in vs])))
        return {"prompt": prompt, "count": count, "pairwise_joint_distance_m": diversity,
                "share_closer_to_example_than_other_prompts": closer}  # fmt: skip

    def ground(self, prompt, word, group, frames=(60, 100)) -> dict:
        mask = np.zeros(self.frames, bool)
        mask[frames[0] : frames[1]] = True
        base_iou, ground_iou = [], []
        for seed in self.seeds:
            base = self.gen(prompt, seed)["joints"][0]
            g = self.gen(prompt, seed, [{"type": "ground", "word": word, "frames": list(frames)}])["joints"][0]
            base_iou.append(iou(active(activity(base, group)), mask))
            ground_iou.append(iou(active(activity(g, group)), mask))
        return {
            "prompt": prompt,
            "word": word,
            "mask": list(frames),
            "iou_baseline": base_iou,
            "iou_grounded": ground_iou,
        }

    def all(self) -> dict:
        return {
            "emphasis_weight": [self.emphasis(p, w, g) for p, w, g in EMPHASIS_CASES],
            "emphasis_scale": [self.emphasis(p, w, g, knob="scale") for p, w, g in EMPHASIS_CASES],
            "erase": [self.erase(*c) for c in ERASE_CASES] + [self.erase(*c, anchored=False) for c in ERASE_CASES],
            "replace": [self.replace(*c) for c in REPLACE_CASES],
            "shift": [self.shift(*c) for c in SHIFT_CASES] + [self.shift(*c, steps=(0, 10)) for c in SHIFT_CASES],
            "variations": [self.variations(p) for p in VARIATION_CASES],
            "ground": [self.ground(*c) for c in GROUND_CASES],
        }


def word_heatmap(engine, prompt: str, frames: int, seed: int, edits=None, threads: int = 2) -> tuple[np.ndarray, list]:
    """Cross-attention of every word over the clip's frames [words, frames], averaged over layers and
    steps (each layer's map resampled to clip frames), from the conditional row 0."""
    import motionclr

    native = getattr(motionclr, "_motionclr", motionclr)
    out = engine.generate(prompt, frames=frames, seed=seed, threads=threads, edits=edits, capture_attention=True,
                          capture_self=False)  # fmt: skip
    words = out["tokens"][0]["words"]
    padded = max(m["map"].shape[0] for m in out["attention"])
    rows = []
    for w in words:
        cols = list(range(w["token_begin"], w["token_end"]))
        curves = [
            native.word_attention_curve(m["map"], cols, frames, padded) for m in out["attention"] if m["row"] == 0
        ]
        rows.append(np.mean(curves, axis=0))
    return np.array(rows), [w["text"] for w in words]


PICTURES = [
    # name, prompt(s), edit plan, row shown
    ("emphasize", "a person waves the right hand", [{"type": "emphasize", "word": "waves", "weight": 0.3}], 0),
    ("erase", "a person kicks", [{"type": "erase", "word": "kicks", "window": [0.5, 1.0]}], 0),
    ("ground", "a person kicks", [{"type": "ground", "word": "kicks", "frames": [60, 100]}], 0),
]


def self_map(engine, prompts, frames: int, seed: int, edits=None, row: int = 0, threads: int = 2) -> np.ndarray:
    """Head-averaged self-attention of the finest layers, averaged over steps [frames, frames]."""
    out = engine.generate(prompts, frames=frames, seed=seed, threads=threads, edits=edits, capture_attention=True,
                          capture_cross=False)  # fmt: skip
    maps = [m["map"] for m in out["attention"] if m["row"] == row and m["conditional"]]
    finest = max(m.shape[0] for m in maps)
    return np.mean([m for m in maps if m.shape[0] == finest], axis=0)[:frames, :frames]


def write_pictures(engine, out_dir: pathlib.Path, frames: int = 120, seed: int = 1) -> list:
    """docs/images/edit-<name>-{before,after}.png: words x frames cross-attention heatmaps (one row of
    cells per word, 3 px per frame), and self-attention maps before and after a shift."""
    from training.eval.png import heatmap, write_png

    written = []
    for name, prompt, plan, _ in PICTURES:
        before, words = word_heatmap(engine, prompt, frames, seed)
        after, _ = word_heatmap(engine, prompt, frames, seed, plan)
        top = max(before.max(), after.max())
        for tag, m in (("before", before), ("after", after)):
            path = out_dir / f"edit-{name}-{tag}.png"
            write_png(path, heatmap(m, top, cell=(16, 3)))
            written.append((path, words))
    shift = [{"type": "shift", "reference": 0, "row": 1, "ratio": 0.25, "steps": [0, 10]}]
    prompts = ["a person kicks", "a person kicks"]
    for tag, plan in (("before", None), ("after", shift)):
        m = self_map(engine, prompts, frames, seed, plan, row=1)
        path = out_dir / f"edit-shift-self-{tag}.png"
        write_png(path, heatmap(m, None, cell=(2, 2)))
        written.append((path, None))
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="models/motionclr-default.safetensors")
    p.add_argument("--evaluator", default="models/evaluator.safetensors")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--json", type=pathlib.Path, help="write the full results here")
    p.add_argument("--pictures", type=pathlib.Path, help="write the docs' heatmaps into this folder and stop")
    a = p.parse_args(argv)
    import motionclr

    if a.pictures:
        for path, words in write_pictures(motionclr.Engine(a.model), a.pictures):
            print(path, "rows:", " ".join(words) if words else "frames x frames")
        return 0

    from training.eval.model import load_evaluator

    evaluator, _ = load_evaluator(pathlib.Path(a.evaluator))
    fx = EditEffects(motionclr.Engine(a.model), evaluator, seeds=a.seeds, threads=a.threads)
    results = fx.all()
    text = json.dumps(results, indent=1)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
