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
threshold of the paper's alignment metric: motionclr.counting.active, which the add-on reads word
attention with too). tests/python/test_edit_effects.py asserts the margins;
docs/editing.md reports the numbers.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
from motionclr import counting, plans
from motionclr.counting import active

RIGHT_ARM = (17, 19, 21)  # shoulder, elbow, wrist
LEFT_ARM = (16, 18, 20)
ARMS = RIGHT_ARM + LEFT_ARM
LEGS = (4, 5, 7, 8, 10, 11)  # knees, ankles, feet
ALL = tuple(range(1, 22))

# The cases use actions the default model was trained on (the Bandai-Namco contents: raising and
# waving hands, walking, running, bowing, ...). Kicks and punches have two takes each there, so
# effects on them say little about the edits. Each case names how its active frames are read:
# "speed" for actions that are movement (walking, running, kicking), "posture" for actions that
# are a held pose (raising hands, bowing), whose speed only marks getting in and out of the pose.
EMPHASIS_CASES = [
    ("a person raises both hands", "raises", ARMS),
    ("a person raises the right hand", "raises", RIGHT_ARM),
    ("a person runs forward", "runs", LEGS),
    ("a person waves the right hand", "waves", RIGHT_ARM),
    ("a person raises the left hand", "raises", LEFT_ARM),
    ("a person walks forward", "walks", LEGS),
]
# Erasing names the whole phrase of the action: on this data "both hands" alone already means
# raising or waving them, and "forward" alone means walking, so erasing only the verb leaves the
# hands up or the legs walking.
ERASE_CASES = [
    ("a person raises both hands", "raises both hands", ARMS, "posture"),
    ("a person waves the right hand", "waves the right hand", RIGHT_ARM, "posture"),
    ("a person raises the right hand", "raises the right hand", RIGHT_ARM, "posture"),
    ("a person runs forward", "runs forward", LEGS, "speed"),
    ("a person walks forward", "walks forward", LEGS, "speed"),
    ("a person bows", "bows", ALL, "posture"),
    ("a person raises the left hand", "raises the left hand", LEFT_ARM, "posture"),
    ("a person kicks", "kicks", LEGS, "speed"),
]
FEATHER = 6  # the erase's default blend, in frames on each side of its window
NEUTRAL_PROMPT = "a person stands still"  # the pose an erased posture is measured against
REPLACE_CASES = [
    ("a person walks forward", "a person runs forward", "runs", LEGS, "speed"),
    ("a person raises the right hand", "a person waves the right hand", "waves", RIGHT_ARM, "posture"),
    ("a person raises the left hand", "a person raises both hands", "both", ARMS, "posture"),
]
SHIFT_CASES = [
    ("a person raises both hands", ARMS, "posture"),
    ("a person raises the right hand", RIGHT_ARM, "posture"),
    ("a person bows", ALL, "posture"),
    ("a person kicks", LEGS, "speed"),
]
VARIATION_CASES = ["a person raises both hands", "a person bows", "a person waves the right hand"]
OTHER_PROMPTS = ["a person walks forward", "a person bows", "a person raises both hands", "a person runs forward"]
# Grounding, like erasing, names the action's whole phrase: the word is hidden from the rest of the
# prompt, so "both hands" left behind would still raise the hands outside the mask. The last two
# cases show that (the verb alone), and the kick is the out-of-distribution check.
GROUND_CASES = [
    ("a person raises both hands", "raises both hands", ARMS, "posture"),
    ("a person raises the left hand", "raises the left hand", LEFT_ARM, "posture"),
    ("a person raises the right hand", "raises the right hand", RIGHT_ARM, "posture"),
    ("a person bows", "bows", ALL, "posture"),
    ("a person waves the right hand", "waves the right hand", RIGHT_ARM, "posture"),
    ("a person runs forward", "runs forward", LEGS, "speed"),
    ("a person walks forward", "walks forward", LEGS, "speed"),
    ("a person kicks", "kicks", LEGS, "speed"),
    ("a person raises both hands", "raises", ARMS, "posture"),
    ("a person waves the right hand", "waves", RIGHT_ARM, "posture"),
]
GROUND_MASKS = [(60, 100), (20, 60)]


POP_FRAMES = 5


def _smooth(x: np.ndarray, sigma: float = 2.0) -> np.ndarray:
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return np.convolve(np.pad(x, r, mode="edge"), k / k.sum(), "valid")


def activity(joints: np.ndarray, group=ALL) -> np.ndarray:
    """Per-frame speed (m/frame) of the group's joints relative to the pelvis, summed, smoothed."""
    local = joints[:, list(group)] - joints[:, :1]
    return _smooth(np.linalg.norm(np.gradient(local, axis=0), axis=-1).sum(-1))


def _body_frame(joints: np.ndarray) -> np.ndarray:
    """Joints relative to the pelvis, turned about the vertical so the hips face +Z on every frame:
    a pose that only turns or travels reads as the same pose."""
    local = joints - joints[:, :1]
    across = joints[:, 2] - joints[:, 1]  # left hip -> right hip
    yaw = np.arctan2(across[:, 2], across[:, 0])  # its heading; rotating by it lays it along +X
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    out = local.copy()
    out[..., 0] = c * local[..., 0] + s * local[..., 2]
    out[..., 2] = -s * local[..., 0] + c * local[..., 2]
    return out


def _rest_pose(neutral: np.ndarray, group) -> np.ndarray:
    """The neutral (standing) take's mean pose of the group's joints, in the body frame."""
    return _body_frame(neutral)[:, list(group)].mean(0)


def posture(joints: np.ndarray, group=ALL, neutral: np.ndarray | None = None) -> np.ndarray:
    """Per-frame distance (m, summed over the group) of the group's joints from a rest pose in the
    body frame, smoothed. For actions that are a held pose (raising hands, bowing) speed only marks
    the moments of getting in and out of it; this marks the frames the pose is held.

    The rest pose is the neutral take's mean pose ("a person stands still", same seed) when one is
    given, else the take's own median pose. The median needs no other take, but a pose held for
    most of the take becomes the median itself, and the frames of standing then read as active."""
    body = _body_frame(joints)[:, list(group)]
    rest = _rest_pose(neutral, group) if neutral is not None else np.median(body, axis=0)
    return _smooth(np.linalg.norm(body - rest, axis=-1).sum(-1))


def curve(joints: np.ndarray, group=ALL, measure: str = "speed", neutral: np.ndarray | None = None) -> np.ndarray:
    """The per-frame activity an action's active frames are read from (see the cases above)."""
    if measure == "speed":
        return activity(joints, group)
    if measure == "posture":
        return posture(joints, group, neutral)
    raise ValueError(f"unknown measure {measure!r}: speed or posture")


def pose_amount(joints: np.ndarray, neutral: np.ndarray, group=ALL, frames: slice = slice(None)) -> float:
    """Mean distance (m per joint) of the group's joints from the neutral take's mean pose, in the
    body frame, over `frames`: how much of a held pose (hands up, bent over) is there."""
    rest = _rest_pose(neutral, group)
    return float(np.linalg.norm(_body_frame(joints)[frames][:, list(group)] - rest, axis=-1).mean())


def energy(joints: np.ndarray, group=ALL, frames: slice = slice(None)) -> float:
    local = joints[:, list(group)] - joints[:, :1]
    v = np.diff(local, axis=0)[frames]
    return float((v**2).sum(-1).mean())


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def circular_lag(a: np.ndarray, b: np.ndarray) -> int:
    """The shift k (in (-T/2, T/2]) that best maps a onto b: b[t] ~ a[t - k]."""
    a, b = a - a.mean(), b - b.mean()
    scores = [float(np.dot(np.roll(a, k), b)) for k in range(len(a))]
    k = int(np.argmax(scores))
    return k - len(a) if k > len(a) // 2 else k


class EditEffects:
    def __init__(self, engine, evaluator=None, seeds=(1, 2, 3), frames: int = 120, threads: int = 2, guidance=None):
        self.engine, self.evaluator = engine, evaluator
        self.seeds, self.frames, self.threads = tuple(seeds), frames, threads
        self.settings = {} if guidance is None else {"guidance": float(guidance)}  # None: the engine's default
        self._neutral = {}

    def neutral(self, seed: int) -> np.ndarray:
        """The standing take of this seed: the rest pose that held poses are measured from."""
        if seed not in self._neutral:
            self._neutral[seed] = self.gen(NEUTRAL_PROMPT, seed)["joints"][0]
        return self._neutral[seed]

    def curve(self, joints, group, measure, seed: int) -> np.ndarray:
        return curve(joints, group, measure, self.neutral(seed) if measure == "posture" else None)

    def gen(self, prompts, seed: int, edits=None, **kw) -> dict:
        return self.engine.generate(prompts, frames=self.frames, seed=seed, threads=self.threads, edits=edits,
                                    **{**self.settings, **kw})  # fmt: skip

    # -- each edit --------------------------------------------------------------------------------
    def emphasis(self, prompt, word, group, weights=(-0.5, -0.25, 0.0, 0.25, 0.5), knob="weight") -> dict:
        """knob "weight": p + w (the released additive form); "scale": p * (1 + 2w) on the same range,
        with the engine's default spread into the other tokens (what the add-on's slider runs)."""
        table = []
        for seed in self.seeds:
            row = []
            for w in weights:
                edit = {"type": "emphasize", "word": word}
                edit[knob] = w if knob == "weight" else plans.emphasis_scale(w)
                row.append(energy(self.gen(prompt, seed, [edit])["joints"][0], group))
            table.append(row)
        e = np.array(table)
        increasing = [bool(np.all(np.diff(r) > 0)) for r in e]
        return {"prompt": prompt, "word": word, "knob": knob, "weights": list(weights), "energy": e.tolist(),
                "monotonic": float(np.mean(increasing)), "ratio_max_min": float(np.mean(e[:, -1] / e[:, 0]))}  # fmt: skip

    def erase(self, prompt, word, group, measure="speed", window=(0.5, 1.0), anchored=True) -> dict:
        """Anchored (what the add-on runs for part of a take): [prompt, prompt] with the erase on row 1
        following row 0 outside the window; otherwise the erase regenerates the whole take. What is
        left of the action inside the window, erased / unedited: the energy for movements, the
        distance from a standing pose for held poses."""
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
            if measure == "posture":
                neutral = self.neutral(seed)
                left = pose_amount(erased, neutral, group, slice(a, b)) / pose_amount(base, neutral, group, slice(a, b))
            else:
                left = energy(erased, group, slice(a, b)) / energy(base, group, slice(a, b))
            inside.append(left)
            outside = slice(0, a - FEATHER)  # the feather blends into the edit: it is part of it
            outside_m.append(float(np.linalg.norm(erased[outside] - base[outside], axis=-1).mean()))
        return {"prompt": prompt, "word": word, "measure": measure, "window": list(window), "anchored": anchored,
                "left_inside": inside, "mean_joint_change_outside_m": outside_m}  # fmt: skip

    def replace(self, reference, edited, word, group, measure="speed") -> dict:
        ious, wins, margins = [], [], []
        text = self.evaluator.embed_texts([reference, edited]) if self.evaluator else None
        for seed in self.seeds:
            out = self.gen([reference, edited], seed, [{"type": "replace", "reference": 0, "row": 1, "word": word}])
            j = out["joints"]
            ious.append(
                iou(active(self.curve(j[0], group, measure, seed)), active(self.curve(j[1], group, measure, seed)))
            )
            if text is not None:
                m = self.evaluator.embed_motions([out["features"][1]])[0]
                d_ref, d_new = np.linalg.norm(text[0] - m), np.linalg.norm(text[1] - m)
                wins.append(bool(d_new < d_ref))
                margins.append(float(d_ref - d_new))
        return {"reference": reference, "edited": edited, "word": word, "active_iou": ious,
                "retrieves_new_words": wins, "distance_margin": margins}  # fmt: skip

    def shift(self, prompt, group, measure="speed", ratio=0.25, steps=(0, 4)) -> dict:
        lags, wanted = [], None
        for seed in self.seeds:
            out = self.gen([prompt, prompt], seed, [{"type": "shift", "reference": 0, "row": 1, "ratio": ratio,
                                                     "steps": list(steps)}])  # fmt: skip
            j = out["joints"]
            # Frames from POP_FRAMES on: a take's first frames settle into the motion whatever the
            # content does, and that transient stays at frame 0 and would dominate the correlation.
            a0 = self.curve(j[0], group, measure, seed)[POP_FRAMES:]
            a1 = self.curve(j[1], group, measure, seed)[POP_FRAMES:]
            lags.append(circular_lag(a0, a1))
            wanted = int(round(ratio * self.frames))
        return {"prompt": prompt, "measure": measure, "ratio": ratio, "steps": list(steps), "wanted_lag": wanted,
                "lags": lags, "errors_of_length": [abs(x - wanted) / self.frames for x in lags]}  # fmt: skip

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

    def ground(self, prompt, word, group, measure="speed", frames=(60, 100), **knobs) -> dict:
        mask = np.zeros(self.frames, bool)
        mask[frames[0] : frames[1]] = True
        base_iou, ground_iou = [], []
        edit = {"type": "ground", "word": word, "frames": list(frames), **knobs}
        for seed in self.seeds:
            base = self.gen(prompt, seed)["joints"][0]
            g = self.gen(prompt, seed, [edit])["joints"][0]
            base_iou.append(iou(active(self.curve(base, group, measure, seed)), mask))
            ground_iou.append(iou(active(self.curve(g, group, measure, seed)), mask))
        return {"prompt": prompt, "word": word, "measure": measure, "mask": list(frames), "knobs": knobs,
                "iou_baseline": base_iou, "iou_grounded": ground_iou}  # fmt: skip

    def all(self) -> dict:
        return {
            "emphasis_weight": [self.emphasis(p, w, g) for p, w, g in EMPHASIS_CASES],
            "emphasis_scale": [self.emphasis(p, w, g, knob="scale") for p, w, g in EMPHASIS_CASES],
            "erase": [self.erase(*c) for c in ERASE_CASES] + [self.erase(*c, anchored=False) for c in ERASE_CASES],
            "replace": [self.replace(*c) for c in REPLACE_CASES],
            "shift": [self.shift(*c, steps=(0, 10)) for c in SHIFT_CASES],
            "variations": [self.variations(p) for p in VARIATION_CASES],
            "ground": [self.ground(*c, frames=m) for c in GROUND_CASES for m in GROUND_MASKS],
        }


def word_heatmap(engine, prompt: str, frames: int, seed: int, edits=None, threads: int = 2) -> tuple[np.ndarray, list]:
    """Cross-attention of every word over the clip's frames [words, frames], averaged over layers and
    steps (each layer's map resampled to clip frames), from the conditional row 0."""
    out = engine.generate(prompt, frames=frames, seed=seed, threads=threads, edits=edits, capture_attention=True,
                          capture_self=False)  # fmt: skip
    words = out["tokens"][0]["words"]
    padded = max(m["map"].shape[0] for m in out["attention"])
    maps = [m["map"] for m in out["attention"] if m["row"] == 0]
    return np.array([counting.word_curve(maps, w, frames, padded) for w in words]), [w["text"] for w in words]


PICTURES = [
    # name, prompt(s), edit plan, row shown
    ("emphasize", "a person raises the right hand", [{"type": "emphasize", "word": "raises", "scale": 2.0}], 0),
    (
        "erase",
        "a person waves the right hand",
        [{"type": "erase", "word": "waves the right hand", "window": [0.5, 1.0]}],
        0,
    ),
    (
        "ground",
        "a person raises both hands",
        [{"type": "ground", "word": "raises both hands", "frames": [60, 100]}],
        0,
    ),
]


def self_map(engine, prompts, frames: int, seed: int, edits=None, row: int = 0, threads: int = 2) -> np.ndarray:
    """Head-averaged self-attention of the finest layers, averaged over steps [frames, frames]."""
    out = engine.generate(prompts, frames=frames, seed=seed, threads=threads, edits=edits, capture_attention=True,
                          capture_cross=False)  # fmt: skip
    return counting.finest(out["attention"], "self", row)[0][:frames, :frames]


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


def _nums(xs, digits: int = 2) -> str:
    return ", ".join(f"{x:.{digits}f}" if isinstance(x, float) else str(x) for x in xs)


def markdown(results: dict) -> str:
    """docs/editing.md's "Measured effects" table from the results of EditEffects.all()."""
    rows = ["| edit | case | measured (seeds in order) |", "|---|---|---|"]
    for key, knob in (("emphasis_scale", "`scale` 0..2"), ("emphasis_weight", "`weight` -0.5..+0.5")):
        for r in results[key]:
            n = len(r["energy"])
            e = np.array(r["energy"])
            rows.append(f"| emphasize {knob} | \"{r['prompt']}\", `{r['word']}` | energy strictly rising in "
                        f"{round(r['monotonic'] * n)}/{n} seeds; energy at the top / bottom of the range "
                        f"{_nums(list(e[:, -1] / e[:, 0]))} |")  # fmt: skip
    for r in results["erase"]:
        how = "anchored to the unedited take" if r["anchored"] else "whole take regenerated"
        left = "pose (distance from standing)" if r["measure"] == "posture" else "energy"
        rows.append(f"| erase [0.5, 1], {how} | \"{r['prompt']}\", `{r['word']}` | {left} left inside / unedited "
                    f"{_nums(r['left_inside'])}; mean joint change before the window and its feather "
                    f"{_nums(r['mean_joint_change_outside_m'], 3)} m |")  # fmt: skip
    for r in results["replace"]:
        wins = sum(r["retrieves_new_words"])
        rows.append(f"| replace | \"{r['reference']}\" -> \"{r['edited']}\" | evaluator prefers the new words "
                    f"{wins}/{len(r['retrieves_new_words'])} (distance margin {_nums(r['distance_margin'])}); "
                    f"active-range IoU with the reference {_nums(r['active_iou'])} |")  # fmt: skip
    for r in results["shift"]:
        rows.append(f"| shift ratio {r['ratio']}, steps {r['steps']} | \"{r['prompt']}\" ({r['measure']}) | "
                    f"lag {_nums(r['lags'])} frames (wanted {r['wanted_lag']}) |")  # fmt: skip
    for r in results["variations"]:
        rows.append(f"| variations x{r['count']} | \"{r['prompt']}\" | pairwise distance "
                    f"{_nums(r['pairwise_joint_distance_m'], 3)} m; share closer to the example than other "
                    f"prompts' motions {_nums(r['share_closer_to_example_than_other_prompts'])} |")  # fmt: skip
    for r in results["ground"]:
        rows.append(f"| ground to frames {r['mask']} | \"{r['prompt']}\", `{r['word']}` ({r['measure']}) | "
                    f"active-frames IoU with the mask {_nums(r['iou_grounded'])} (without the edit "
                    f"{_nums(r['iou_baseline'])}) |")  # fmt: skip
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="models/motionclr-default.safetensors")
    p.add_argument("--evaluator", default="models/evaluator.safetensors")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--json", type=pathlib.Path, help="write the full results here")
    p.add_argument("--pictures", type=pathlib.Path, help="write the docs' heatmaps into this folder and stop")
    p.add_argument("--markdown", type=pathlib.Path, help="render a --json file as docs/editing.md's table and stop")
    a = p.parse_args(argv)
    if a.markdown:
        print(markdown(json.loads(a.markdown.read_text())), end="")
        return 0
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
