"""Does a fine-tuned model do the actions its new data brought? Kinematic checks for the CMU set.

    PYTHONPATH=build/python python -m training.eval.new_actions --model M [--model M2 ...]
    python -m training.eval.new_actions --calibrate [--dataset .cache/mocap/cmu]   # real clips

The bundled model's data has no jumps, climbing, sitting or dribbling; the CMU library
(../shared/data/cmu-iclone, imported with training.import_mocap) has all four. Each action gets a
few sentences written for this check in the words people type (none is a CMU description or
KIT-ML sentence of the set: checked against the imported dataset when it is present) and a
predicate on the generated joints, the ones docs/training.md "Teach it your own motions" names:

- jump: both feet leave the floor at once (the lower foot at least JUMP_CLEARANCE above the
  clip's floor in some frame);
- climb: the hands go above the head repeatedly (at least CLIMB_REACHES separate reaches of a
  wrist above the head, counted per hand);
- sit: the pelvis drops (its height over the lower foot stays at least SIT_DROP below the
  clip's standing height for a second: a seat, not a jump's crouch; over the feet, not the floor,
  since the CMU set sits on a climbing frame with the legs dangling);
- dribble: one hand bounces (one wrist goes up and down at least DRIBBLE_BOUNCES times by
  DRIBBLE_SWING or more relative to the neck, kept low, beside the hips, while the other hand
  does not: a punch bounces high, a crossover uses both hands).

Each sentence is generated with 3 seeds at 6 s. `--calibrate` runs the predicates on the real
imported clips of each action and on the other clips (walks, dances, swordplay), and prints both
pass rates: a predicate must pass on its action's real clips and seldom elsewhere. The numbers it
printed are in docs/training.md.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import sys

import numpy as np

from training.data import describe as D
from training.data import skeleton

REPO = pathlib.Path(__file__).resolve().parents[2]
FRAMES = 120  # 6 s at 20 fps
SEEDS = (1, 2, 3)

JUMP_CLEARANCE = 0.15  # m: both feet this far above the floor at once (real walks: 0.03-0.09)
CLIMB_REACHES = 3  # separate reaches of a wrist above the head (one raise of both hands is 2)
REACH_ABOVE, REACH_RESET = 0.05, -0.05  # m over the head: a reach, and back below to count the next
SIT_DROP, SIT_HOLD = 0.25, 20  # m of pelvis drop over the feet, held this many frames (1 s)
DRIBBLE_BOUNCES, DRIBBLE_SWING = 4, 0.15  # vertical reversals of one wrist, and their size in m
DRIBBLE_OTHER = 2  # at most this many of the other wrist
DRIBBLE_LOW = 0.15  # m: the bouncing wrist's median height over the pelvis at most this

FEET = (D.L_ANKLE, D.R_ANKLE, D.L_FOOT, D.R_FOOT)


def measures(joints: np.ndarray) -> dict:
    """What the predicates read, from joints [T, 22, 3] (20 fps, Y up)."""
    feet = joints[:, FEET, 1]
    floor = float(np.percentile(feet.min(1), 2))
    left = np.minimum(joints[:, D.L_ANKLE, 1], joints[:, D.L_FOOT, 1]) - floor
    right = np.minimum(joints[:, D.R_ANKLE, 1], joints[:, D.R_FOOT, 1]) - floor
    over = D.wrist_height_over_head(joints)
    reaches = []
    for side in range(2):
        count, up = 0, False
        for v in over[:, side]:
            if not up and v > REACH_ABOVE:
                count, up = count + 1, True
            elif up and v < REACH_RESET:
                up = False
        reaches.append(count)
    over_feet = joints[:, D.PELVIS, 1] - feet.min(1)
    held = np.lib.stride_tricks.sliding_window_view(over_feet, min(SIT_HOLD, len(over_feet))).max(1)
    bounces = [D.lateral_reversals(joints, w, DRIBBLE_SWING, "vertical") for w in (D.L_WRIST, D.R_WRIST)]
    hand = int(np.argmax(bounces))
    wrist = (D.L_WRIST, D.R_WRIST)[hand]
    return {
        "both_off": float(np.minimum(left, right).max()),
        "reaches": int(sum(reaches)),
        "pelvis_drop": float(np.percentile(over_feet, 95) - held.min()),
        "bounces": int(bounces[hand]),
        "other_bounces": int(bounces[1 - hand]),
        "bounce_height": float(np.median(joints[:, wrist, 1] - joints[:, D.PELVIS, 1])),
    }


def jump(m):
    return m["both_off"] >= JUMP_CLEARANCE


def climb(m):
    return m["reaches"] >= CLIMB_REACHES


def sit(m):
    return m["pelvis_drop"] >= SIT_DROP


def dribble(m):
    return m["bounces"] >= DRIBBLE_BOUNCES and m["other_bounces"] <= DRIBBLE_OTHER and m["bounce_height"] <= DRIBBLE_LOW


PREDICATES = {f.__name__: f for f in (jump, climb, sit, dribble)}

# (action, sentence). Written for this check; none is a caption of the CMU set.
SENTENCES = [
    ("jump", "A person jumps up and down on the spot."),
    ("jump", "Someone leaps forward, landing on both feet."),
    ("jump", "The man does a few hops with his feet together."),
    ("jump", "A kid jumps as high as they can."),
    ("climb", "A person climbs up a ladder."),
    ("climb", "Someone is climbing, reaching up with one hand after the other."),
    ("climb", "The man climbs up the wall."),
    ("climb", "A person scrambles up a climbing frame."),
    ("sit", "A person sits down."),
    ("sit", "Someone takes a seat and rests."),
    ("sit", "The woman lowers herself to sit on the ground."),
    ("sit", "A man walks over and sits down."),
    ("dribble", "A person dribbles a basketball."),
    ("dribble", "Someone bounces a ball with one hand while walking."),
    ("dribble", "A basketball player dribbles the ball forward."),
    ("dribble", "The man walks forward bouncing a basketball."),
]

# Which imported takes show each action (CMU descriptions), for --calibrate: a take counts for an
# action when a caption of its window names it.
CALIBRATION_WORDS = {"jump": r"\bjump", "climb": r"\bclimb", "sit": r"\bsits?\b", "dribble": r"dribbl"}


def _normal(text: str) -> str:
    return re.sub(r"[^a-z0-9 ]", "", text.lower()).strip()


def default_dataset() -> pathlib.Path | None:
    root = REPO / ".cache" / "mocap" / "cmu"
    return root if (root / "index.json").is_file() else None


def check_not_captions(root: pathlib.Path | None) -> None:
    if root is None:
        print(
            "note: no imported CMU dataset (.cache/mocap/cmu), so the sentences were not checked against its captions"
        )
        return
    items = json.loads((root / "index.json").read_text())["items"]
    captions = {_normal(c) for it in items for c in it["captions"]}
    clash = [s for _, s in SENTENCES if _normal(s) in captions]
    if clash:
        raise SystemExit(f"check sentences equal to captions of {root}: {clash}")


def calibrate(root: pathlib.Path) -> dict:
    """Pass rates of each predicate on the real clips of its action and on every other clip."""
    items = [it for it in json.loads((root / "index.json").read_text())["items"] if not it["mirrored"]]
    features = np.load(root / "features.npy", mmap_mode="r")
    clips = [np.asarray(features[it["start"] : it["start"] + it["length"]]) for it in items]
    joints = [skeleton.features_to_joints(c)[:FRAMES] for c in clips]  # the first 6 s, as generated
    report = {}
    for action, pattern in CALIBRATION_WORDS.items():
        own = [any(re.search(pattern, c.lower()) for c in it["captions"]) for it in items]
        results = [PREDICATES[action](measures(j)) for j in joints]
        mine = [r for r, o in zip(results, own) if o]
        rest = [r for r, o in zip(results, own) if not o]
        report[action] = {"own_clips": len(mine), "own_pass": float(np.mean(mine)) if mine else None,
                          "other_clips": len(rest), "other_pass": float(np.mean(rest)) if rest else None}  # fmt: skip
        print(f"{action:8s} own {len(mine):3d} clips pass {report[action]['own_pass']:.2f}   "
              f"others {len(rest):3d} clips pass {report[action]['other_pass']:.2f}")  # fmt: skip
    return report


def run_check(model: pathlib.Path, threads: int, frames: int = FRAMES, seeds=SEEDS) -> dict:
    from training.eval.generation import engine_joints

    takes = engine_joints(model, [s for _, s in SENTENCES], threads, frames, seeds)
    results = {s: {"action": a, "passes": [], "measures": []} for a, s in SENTENCES}
    for joints in takes.values():
        for k, (action, sentence) in enumerate(SENTENCES):
            m = measures(joints[k])
            results[sentence]["passes"].append(bool(PREDICATES[action](m)))
            results[sentence]["measures"].append({k2: round(float(v), 3) for k2, v in m.items()})
    per_action = {}
    for r in results.values():
        per_action.setdefault(r["action"], []).extend(r["passes"])
    return {
        "model": str(model),
        "per_action": {a: float(np.mean(v)) for a, v in per_action.items()},
        "overall": float(np.mean([p for r in results.values() for p in r["passes"]])),
        "seeds": list(seeds),
        "frames": frames,
        "results": results,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=pathlib.Path, action="append", help="a model file (repeatable)")
    parser.add_argument("--dataset", type=pathlib.Path, default=None, help="the imported CMU dataset")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--calibrate", action="store_true", help="run the predicates on the real clips instead")
    parser.add_argument("--json", type=pathlib.Path, help="write the full results (every measure) here")
    parser.add_argument("--verbose", action="store_true", help="print every sentence's measures")
    args = parser.parse_args(argv)
    root = args.dataset or default_dataset()
    if args.calibrate:
        if root is None:
            raise SystemExit("no imported dataset: import the CMU set first (docs/training.md)")
        print(json.dumps({"calibration": calibrate(root)}))
        return 0
    check_not_captions(root)
    models = args.model or [REPO / "models" / "motionclr-default.safetensors"]
    summaries = []
    for model in models:
        s = run_check(model, args.threads)
        summaries.append(s)
        print(f"{model.name}: " + ", ".join(f"{a} {v:.2f}" for a, v in s["per_action"].items())
              + f"; overall {s['overall']:.2f}")  # fmt: skip
        if args.verbose:
            for sentence, r in s["results"].items():
                print(f"  {r['passes']} {sentence} " + "; ".join(json.dumps(m) for m in r["measures"]))
    if args.json:
        args.json.write_text(json.dumps(summaries, indent=1))
    print(json.dumps([{k: v for k, v in s.items() if k != "results"} for s in summaries]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
