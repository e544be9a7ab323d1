"""Does the model do what people type? Crowd-style sentences, each checked by a kinematic predicate.

    PYTHONPATH=build/python python -m training.eval.probe --model models/motionclr-default.safetensors
    PYTHONPATH=build/python python -m training.eval.probe --calibrate     # predicates on real clips

Every sentence below was written for this probe in the words people use for motion data (crowd
captions, user prompts), and none equals a training caption (checked against the dataset cache
when it is present). Each names a content of the training data and a predicate on the generated
joints: travel speed and direction along the body's facing, heading change, wrist heights with
side-to-side reversals for waves, the kicking foot's lift, punch reach along the facing, the
head's drop for a bow, root drift for standing. Each sentence is generated with 3 seeds at 6 s;
the probe prints the pass rate per content and overall, then one JSON line.

The thresholds were calibrated on the real validation clips of each content (`--calibrate` runs
every predicate on them and on the other contents' clips, and reports both pass rates): every
predicate passes on its own content's real clips. Contents with a single take (punch, call,
respond) have no validation clips; their predicates were calibrated on the take's training
windows, which `--calibrate` says.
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


def measures(joints: np.ndarray) -> dict:
    """Every quantity a predicate reads, from joints [T, 22, 3] (20 fps, Y up)."""
    seconds = (len(joints) - 1) / D.FPS
    fwd, left = D.displacement_along_facing(joints)
    speed = D.root_speed(joints)
    over_shoulder = np.stack(
        [joints[:, D.L_WRIST, 1] - joints[:, D.L_SHOULDER, 1], joints[:, D.R_WRIST, 1] - joints[:, D.R_SHOULDER, 1]], -1
    )
    over_head = D.wrist_height_over_head(joints)
    lift_l, lift_r = D.foot_lift(joints)
    reach_l, reach_r = D.punch_reach(joints)
    limbs = [D.L_WRIST, D.R_WRIST, D.L_ANKLE, D.R_ANKLE]
    limb_speed = np.linalg.norm(np.diff(joints[:, limbs] - joints[:, None, D.PELVIS], axis=0), axis=-1) * D.FPS
    wrist_speed = np.linalg.norm(np.diff(joints[:, [D.L_WRIST, D.R_WRIST]], axis=0), axis=-1) * D.FPS
    drift = np.linalg.norm(joints[:, D.PELVIS, [0, 2]] - joints[0, D.PELVIS, [0, 2]], axis=-1)
    tail = int(0.75 * D.FPS)
    return {
        "forward_speed": fwd / seconds,
        "left_speed": left / seconds,
        "speed": float(speed.mean()),
        "yaw": D.yaw_change(joints),
        "drift": float(drift.max()),
        "head_drop": D.head_drop(joints),
        "raise_l": float(over_shoulder[:, 0].max()),
        "raise_r": float(over_shoulder[:, 1].max()),
        "head_l": float(over_head[:, 0].max()),
        "head_r": float(over_head[:, 1].max()),
        "end_l": float(over_shoulder[-5:, 0].mean()),
        "end_r": float(over_shoulder[-5:, 1].mean()),
        "rev_l": D.lateral_reversals(joints, D.L_WRIST),
        "rev_r": D.lateral_reversals(joints, D.R_WRIST),
        "rev_any": max(
            D.lateral_reversals(joints, w, axis=a)
            for w in (D.L_WRIST, D.R_WRIST)
            for a in ("lateral", "vertical", "forward")
        ),
        "lift_l": lift_l,
        "lift_r": lift_r,
        "reach_l": reach_l,
        "reach_r": reach_r,
        "limb_speed": float(limb_speed.mean()),
        "wrist_peak": float(wrist_speed.max()),
        # Fastest second before the final 0.75 s: a stop must have been going somewhere first.
        "moving_speed": float(np.convolve(speed[:-tail], np.ones(D.FPS) / D.FPS, "valid").max())
        if len(speed) > tail + D.FPS
        else 0.0,
        "tail_speed": float(speed[-tail:].mean()),
    }


def _side(m: dict, key: str, side: str) -> float:
    return m[f"{key}_{side[0]}"]


def _other(side: str) -> str:
    return "right" if side == "left" else "left"


# Predicates: f(measures, side) -> bool. Thresholds from --calibrate (docs/probe.md). A wrist "at
# rest" hangs about 0.5 m below its shoulder; many raises (elderly, feminine styles) stop at
# shoulder height, so "raised" means within 8 cm of the shoulder or above.
RAISED, AT_REST = -0.08, -0.3


def walk(m, side=None):
    return (0.4 < m["forward_speed"] and m["speed"] < 2.0 and abs(m["yaw"]) < 45
            and abs(m["left_speed"]) < 0.6 * m["forward_speed"])  # fmt: skip


def run(m, side=None):
    return m["forward_speed"] > 1.4 and abs(m["yaw"]) < 60


def backward(m, side=None):
    return m["forward_speed"] < -0.35


def sideways(m, side):
    sign = 1.0 if side == "left" else -1.0
    return sign * m["left_speed"] > 0.15 and abs(m["yaw"]) < 45


def turn(m, side):
    sign = 1.0 if side == "left" else -1.0
    return sign * m["yaw"] > 45 and m["speed"] > 0.4


def stand(m, side=None):
    return (m["drift"] < 0.3 and m["limb_speed"] < 0.5 and max(m["raise_l"], m["raise_r"]) < -0.2
            and m["head_drop"] < 0.08)  # fmt: skip


def stop(m, side=None):
    return m["moving_speed"] > 0.35 and m["tail_speed"] < 0.3


def bow(m, side=None):
    return m["head_drop"] > 0.08 and m["drift"] < 0.6


def raise_hand(m, side):
    if side == "both":
        return min(m["raise_l"], m["raise_r"]) > RAISED and m["speed"] < 0.5
    return _side(m, "raise", side) > RAISED and _side(m, "raise", _other(side)) < AT_REST and m["speed"] < 0.5


def raise_and_lower(m, side):
    if not raise_hand(m, side):
        return False
    ends = [m["end_l"], m["end_r"]] if side == "both" else [_side(m, "end", side)]
    peaks = [m["raise_l"], m["raise_r"]] if side == "both" else [_side(m, "raise", side)]
    return all(p - e > 0.2 for p, e in zip(peaks, ends))


def wave(m, side):
    if side == "both":
        return min(m["raise_l"], m["raise_r"]) > RAISED and max(m["rev_l"], m["rev_r"]) >= 3 and m["speed"] < 0.5
    return (_side(m, "raise", side) > RAISED and _side(m, "rev", side) >= 2
            and _side(m, "raise", _other(side)) < AT_REST and m["speed"] < 0.5)  # fmt: skip


def wave_any(m, side=None):
    return m["rev_any"] >= 1 and max(m["raise_l"], m["raise_r"]) > -0.25 and m["speed"] < 0.5


def kick(m, side):
    lift = m["lift_l"] if side == "left" else m["lift_r"]
    other = m["lift_r"] if side == "left" else m["lift_l"]
    if side is None:
        lift, other = max(m["lift_l"], m["lift_r"]), 0.0
    return lift > 0.3 and lift > other and m["speed"] < 1.0


def punch(m, side):
    reach = max(m["reach_l"], m["reach_r"]) if side is None else _side(m, "reach", side)
    return reach > 0.3 and m["wrist_peak"] > 2.5 and m["speed"] < 1.0


def slash(m, side=None):
    return max(m["raise_l"], m["raise_r"]) > 0.1 and m["wrist_peak"] > 3.0 and m["speed"] < 1.0


def dance(m, side=None):
    return m["limb_speed"] > 0.6 and abs(m["forward_speed"]) < 0.8


def gesture(m, side=None):  # call, guide, respond: a hand brought up or out while standing
    return (max(m["raise_l"], m["raise_r"]) > -0.3 or max(m["reach_l"], m["reach_r"]) > 0.3) and m["speed"] < 0.5


PREDICATES = {f.__name__: f for f in (walk, run, backward, sideways, turn, stand, stop, bow, raise_hand,
                                      raise_and_lower, wave, wave_any, kick, punch, slash, dance, gesture)}  # fmt: skip

# (content, predicate, side, sentence). Written for this probe; none is a training caption.
SENTENCES = [
    ("walk", "walk", None, "A person walks forward at a normal pace."),
    ("walk", "walk", None, "someone walking straight"),
    ("walk", "walk", None, "The man strolls ahead casually."),
    ("walk", "walk", None, "a human walks forward in a straight line for a while"),
    ("run", "run", None, "A person is jogging forward at an easy pace."),
    ("run", "run", None, "someone runs forward quickly"),
    ("run", "run", None, "The woman runs ahead down the road."),
    ("dash", "run", None, "A man sprints forward as fast as he can."),
    ("dash", "run", None, "a person dashing ahead"),
    ("walk-back", "backward", None, "A human walking backwards."),
    ("walk-back", "backward", None, "the person takes steps backward"),
    ("walk-back", "backward", None, "Someone is moving backwards slowly."),
    ("walk-left", "sideways", "left", "A person walks sideways to their left."),
    ("walk-left", "sideways", "left", "someone steps over to the left side"),
    ("walk-right", "sideways", "right", "A man walks sideways to the right."),
    ("walk-right", "sideways", "right", "the person moves towards the right"),
    ("walk-turn-left", "turn", "left", "A person walks forward and then turns left."),
    ("walk-turn-left", "turn", "left", "someone walking while turning to the left"),
    ("walk-turn-right", "turn", "right", "A person walks and makes a turn to the right."),
    ("walk-turn-right", "turn", "right", "the man walks ahead and curves off to the right"),
    ("stand", "stand", None, "a person stands still"),
    ("stand", "stand", None, "Somebody is standing in one place without moving."),
    ("stand", "stand", None, "The figure stands and waits."),
    ("stop", "stop", None, "A person runs 4 steps and stops."),
    ("stop", "stop", None, "someone walks forward a few steps and then stops"),
    ("stop", "stop", None, "A man walks and comes to a halt."),
    ("bow", "bow", None, "A person bows to someone in front of them."),
    ("bow", "bow", None, "the man bends forward to take a bow"),
    ("bow", "bow", None, "Somebody bows politely and stands back up."),
    ("bye", "wave_any", None, "A person waves goodbye to a friend."),
    ("bye", "wave_any", None, "someone waving bye"),
    ("byebye", "wave_any", None, "A woman waves goodbye again and again."),
    ("byebye", "wave_any", None, "the person keeps waving farewell"),
    ("guide", "gesture", None, "A person points to show the direction."),
    ("guide", "gesture", None, "someone guides another person with their hand"),
    ("respond", "gesture", None, "A person reacts to someone with a hand gesture."),
    ("respond", "gesture", None, "someone answering with a gesture"),
    ("call", "gesture", None, "A person beckons someone to come over."),
    ("call", "gesture", None, "the man calls a friend over with his hand"),
    ("punch", "punch", "left", "A person throws a punch with their left hand."),
    ("punch", "punch", "right", "A person performs a punch with their right hand."),
    ("punch", "punch", None, "someone punching forward"),
    ("kick", "kick", "left", "Somebody kicks something with his left foot."),
    ("kick", "kick", "right", "A person kicks hard with the right leg."),
    ("kick", "kick", None, "a man kicking forward"),
    ("slash", "slash", None, "A person swings a sword at an enemy."),
    ("slash", "slash", None, "someone slashing with a blade"),
    ("dance-short", "dance", None, "A person dances happily."),
    ("dance-short", "dance", None, "someone is dancing to a song"),
    ("wave-both-hands", "wave", "both", "A person waves both arms above their head."),
    ("wave-both-hands", "wave", "both", "someone waving at a friend with both hands"),
    ("wave-left-hand", "wave", "left", "A person waves their left hand."),
    ("wave-left-hand", "wave", "left", "the man says hello by waving his left hand"),
    ("wave-right-hand", "wave", "right", "A woman waves with her right hand."),
    ("wave-right-hand", "wave", "right", "someone waving the right arm in the air"),
    ("raise-up-both-hands", "raise_hand", "both", "A person puts both of their hands up."),
    ("raise-up-both-hands", "raise_and_lower", "both", "A person raises both hands and moves them back down."),
    ("raise-up-both-hands", "raise_hand", "both", "the person lifts their hands up over their head"),
    ("raise-up-left-hand", "raise_hand", "left", "A person raises their left hand to ask a question."),
    ("raise-up-left-hand", "raise_hand", "left", "someone lifting up the left arm"),
    ("raise-up-left-hand", "raise_and_lower", "left", "A man lifts his left arm and then lowers it."),
    ("raise-up-right-hand", "raise_hand", "right", "A person raises their right hand high."),
    ("raise-up-right-hand", "raise_hand", "right", "someone puts up the right hand"),
    ("raise-up-right-hand", "raise_and_lower", "right", "A woman raises her right arm and lowers it again."),
]  # fmt: skip

# Which predicate calibrates on which content's real clips (the "stop" sentences read the
# stop motions, locomotion followed by standing).
CALIBRATION = {
    "walk": [("walk", None)], "run": [("run", None)], "dash": [("run", None)],
    "walk-back": [("backward", None)], "walk-left": [("sideways", "left")], "walk-right": [("sideways", "right")],
    "walk-turn-left": [("turn", "left")], "walk-turn-right": [("turn", "right")], "stand": [("stand", None)],
    "stop": [("stop", None)], "bow": [("bow", None)], "bye": [("wave_any", None)], "byebye": [("wave_any", None)],
    "guide": [("gesture", None)], "respond": [("gesture", None)], "call": [("gesture", None)],
    "punch": [("punch", "facts")], "kick": [("kick", "facts")], "slash": [("slash", None)],
    "dance-short": [("dance", None)], "wave-both-hands": [("wave", "both")], "wave-left-hand": [("wave", "left")],
    "wave-right-hand": [("wave", "right")], "raise-up-both-hands": [("raise_hand", "both"), ("raise_and_lower", "both")],
    "raise-up-left-hand": [("raise_hand", "left"), ("raise_and_lower", "left")],
    "raise-up-right-hand": [("raise_hand", "right"), ("raise_and_lower", "right")],
}  # fmt: skip


def _normal(text: str) -> str:
    return re.sub(r"[^a-z0-9 ]", "", text.lower()).strip()


def dataset_root() -> pathlib.Path | None:
    from training.data.build_dataset import VERSION

    found = sorted((REPO / ".cache" / "dataset").glob(f"{VERSION}-*/index.json"))
    return found[-1].parent if found else None


def check_not_training_captions(root: pathlib.Path | None) -> None:
    if root is None:
        print("note: no dataset cache, so the probe sentences were not checked against training captions")
        return
    items = json.loads((root / "index.json").read_text())["items"]
    train = {_normal(c) for it in items if it["split"] == "train" for c in it["captions"]}
    clash = [s for _, _, _, s in SENTENCES if _normal(s) in train]
    if clash:
        raise SystemExit(f"probe sentences equal to training captions: {clash}")


def calibrate(root: pathlib.Path, verbose: bool = False) -> dict:
    """Runs every predicate on the real clips of its content (val, else train) and of other contents."""
    items = json.loads((root / "index.json").read_text())["items"]
    features = np.load(root / "features.npy", mmap_mode="r")
    by_content = {}
    for it in items:
        content = "stop" if it["group"] == "stop" and it["content"].endswith("+stand") else it["content"]
        if it["group"] == "composition" or (it["group"] == "stop" and content != "stop"):
            continue
        by_content.setdefault(content, {"val": [], "train": []})[it["split"]].append(it)
    report = {}
    for content, checks in CALIBRATION.items():
        pools = by_content.get(content, {"val": [], "train": []})
        split = "val" if pools["val"] else "train"
        clips = pools[split][:60]
        for name, side in checks:
            passed, others, n_others = 0, 0, 0
            for it in clips:
                j = skeleton.features_to_joints(np.asarray(features[it["start"] + 1 : it["start"] + it["length"]]))
                s = it.get("facts", {}).get("side") if side == "facts" else side
                ok = bool(PREDICATES[name](measures(j), s))
                passed += ok
                if not ok and verbose:
                    print(f"    fails on {it['id']}: " + ", ".join(f"{k} {v:.2f}" for k, v in measures(j).items()))
            for other, pool in by_content.items():
                if other == content or not pool["val"]:
                    continue
                for it in pool["val"][:4]:
                    j = skeleton.features_to_joints(np.asarray(features[it["start"] + 1 : it["start"] + it["length"]]))
                    s = "left" if side == "facts" else side
                    others += bool(PREDICATES[name](measures(j), s))
                    n_others += 1
            key = f"{content}:{name}" + (f"({side})" if side else "")
            report[key] = {"split": split, "clips": len(clips), "pass": passed / max(1, len(clips)),
                           "other_contents_pass": others / max(1, n_others)}  # fmt: skip
            print(f"{key:42s} {split:5s} {len(clips):3d} clips  own {passed / max(1, len(clips)):.2f}  "
                  f"others {others / max(1, n_others):.2f}")  # fmt: skip
    return report


def run_probe(model: pathlib.Path, threads: int, frames: int = FRAMES, seeds=SEEDS) -> dict:
    from training.eval.generation import engine_joints

    takes = engine_joints(model, [s for _, _, _, s in SENTENCES], threads, frames, seeds)
    results = {}
    for joints in takes.values():
        for k, (content, name, side, sentence) in enumerate(SENTENCES):
            m = measures(joints[k])
            results.setdefault(sentence, {"content": content, "predicate": name, "side": side, "passes": []})
            results[sentence]["passes"].append(bool(PREDICATES[name](m, side)))
            results[sentence].setdefault("measures", []).append({k2: round(float(v), 3) for k2, v in m.items()})
    per_content = {}
    for r in results.values():
        per_content.setdefault(r["content"], []).extend(r["passes"])
    summary = {
        "model": str(model),
        "overall": float(np.mean([p for r in results.values() for p in r["passes"]])),
        "per_content": {c: float(np.mean(v)) for c, v in sorted(per_content.items())},
        "sentences": len(SENTENCES),
        "seeds": list(seeds),
        "frames": frames,
    }
    summary["min_content"] = min(summary["per_content"].values())
    return summary | {"results": results}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=pathlib.Path, default=REPO / "models" / "motionclr-default.safetensors")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--calibrate", action="store_true", help="run the predicates on real clips instead")
    parser.add_argument("--json", type=pathlib.Path, help="write the full result (every measure) here")
    parser.add_argument("--verbose", action="store_true", help="print every failing sentence")
    args = parser.parse_args(argv)
    root = dataset_root()
    if args.calibrate:
        if root is None:
            raise SystemExit("no dataset cache: run python -m training.data.build_dataset first")
        report = calibrate(root, args.verbose)
        print(json.dumps({"calibration": report}))
        return 0
    check_not_training_captions(root)
    summary = run_probe(args.model, args.threads)
    for content, rate in summary["per_content"].items():
        print(f"{content:22s} {rate:.2f}")
    print(f"{'overall':22s} {summary['overall']:.3f}  ({summary['sentences']} sentences x {len(SEEDS)} seeds)")
    if args.verbose:
        for sentence, r in summary["results"].items():
            if not all(r["passes"]):
                print(f"  fail {r['passes']} {r['predicate']}({r['side']}): {sentence}")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: v for k, v in summary.items() if k != "results"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
