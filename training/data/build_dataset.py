"""Builds the HumanML3D-format training set from the Bandai-Namco motion capture.

    python -m training.data.build_dataset [--source DIR_OR_TAR_OR_PACK] [--out .cache/dataset]

The source may also be a pack of the clips' joints (training/data/pack.py, made by
`python -m training.gpu_run pack`), for machines without the motion capture.

Steps per clip: full BVH forward kinematics, mapping onto the 22-joint SMPL skeleton (spine2 is
interpolated: the source has one spine joint fewer), centimetres -> metres, 30 -> 20 fps, then the
HumanML3D pipeline (target bone lengths, floor at 0, facing +Z, 263-d features). Every clip is also
mirrored left/right with its caption's sides swapped. Takes are split train/validation (a take and
its mirror always land on the same side). Compositions of two or three clips with blended
transitions are added with their segment frame ranges.

The output folder holds features.npy (all frames, float32), index.json (one item per motion),
mean.npy / std.npy (train split, feat_bias 5) and is reused when the inputs and code version match.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import random
import sys
import tarfile

import numpy as np

from training.data import captions as cap
from training.data import pack, skeleton
from training.data.bvh import parse_bvh, world_positions

# Bump when the processing changes, so caches rebuild. v3: captions longer than the text
# encoder's 30 word pieces are not written. v4: windows of a rare take that are mostly standing
# still (a dancer waiting for the music) are not written as that take's action. v5: standing
# clips are also captioned with a bare subject ("A person."), the empty action of the edits. v6:
# every other clip also gets plain "a person <phrase>" sentences (captions.plain_captions).
VERSION = "bn-v6"
SOURCE_FPS, TARGET_FPS = 30.0, 20
MIN_FRAMES, MAX_FRAMES = 40, 196
VAL_FRACTION = 0.1
TRANSITION = 8  # frames of cross-fade between composed segments

# SMPL-22 joint -> Bandai-Namco joint (or a blend of two joints with a weight on the second)
SMPL_FROM_BANDAI = {
    0: "Hips", 1: "UpperLeg_L", 2: "UpperLeg_R", 3: "Spine", 4: "LowerLeg_L", 5: "LowerLeg_R",
    6: ("Spine", "Chest", 0.5), 7: "Foot_L", 8: "Foot_R", 9: "Chest", 10: "Toes_L", 11: "Toes_R",
    12: "Neck", 13: "Shoulder_L", 14: "Shoulder_R", 15: "Head", 16: "UpperArm_L", 17: "UpperArm_R",
    18: "LowerArm_L", 19: "LowerArm_R", 20: "Hand_L", 21: "Hand_R",
}  # fmt: skip


def default_source() -> pathlib.Path:
    return (
        pathlib.Path(__file__).resolve().parents[3] / "shared" / "data" / "bandai-namco" / "bandai-namco-train.tar.xz"
    )


def locate_datasets(source: pathlib.Path, cache: pathlib.Path) -> list:
    """Returns the Bandai-Namco-Research-Motiondataset-N folders, extracting a tarball if needed."""
    if source.is_file():
        target = cache / "extracted"
        marker = target / ".done"
        if not marker.exists():
            print(f"extracting {source} ...", flush=True)
            target.mkdir(parents=True, exist_ok=True)
            with tarfile.open(source) as tar:
                tar.extractall(target, filter="data")
            marker.write_text("ok")
        source = target
    found = sorted(p for p in source.rglob("Bandai-Namco-Research-Motiondataset-*") if (p / "data").is_dir())
    if not found:
        raise FileNotFoundError(f"no Bandai-Namco-Research-Motiondataset-N/data folder under {source}")
    return found


def bandai_to_smpl(motion) -> np.ndarray:
    pos = world_positions(motion) / 100.0  # cm -> m
    index = {n: i for i, n in enumerate(motion.names)}
    out = np.zeros((len(pos), 22, 3))
    for j, src in SMPL_FROM_BANDAI.items():
        if isinstance(src, tuple):
            a, b, w = src
            out[:, j] = (1 - w) * pos[:, index[a]] + w * pos[:, index[b]]
        else:
            out[:, j] = pos[:, index[src]]
    return out


def resample(positions: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    duration = (len(positions) - 1) / src_fps
    n = int(np.floor(duration * dst_fps + 1e-9)) + 1
    t = np.arange(n) * (src_fps / dst_fps)
    i0 = np.minimum(np.floor(t).astype(int), len(positions) - 1)
    i1 = np.minimum(i0 + 1, len(positions) - 1)
    w = (t - i0)[:, None, None]
    return (1 - w) * positions[i0] + w * positions[i1]


def read_labels(dataset_dir: pathlib.Path) -> tuple[list, list]:
    def load(name):
        lines = (dataset_dir / "cfg" / name).read_text().split()
        return [ln.split("_", 1)[1] for ln in lines]  # "dataset-1_walk" -> "walk"

    return load("content_label.txt"), load("style_label.txt")


def list_clips(dataset_dirs: list) -> list:
    clips = []
    for d in dataset_dirs:
        contents, styles = read_labels(d)
        for bvh in sorted((d / "data").glob("*.bvh")):
            label = json.loads(bvh.with_suffix(".json").read_text())
            clips.append(
                {"path": bvh, "take": bvh.stem, "content": contents[label["content"]], "style": styles[label["style"]]}
            )
    return clips


def split_takes(clips: list, seed: int = 0) -> dict:
    """Validation takes: VAL_FRACTION of each content label's takes, chosen by a seeded shuffle."""
    by_content = {}
    for c in clips:
        by_content.setdefault(c["content"], []).append(c["take"])
    rng = random.Random(seed)
    split = {}
    for content in sorted(by_content):
        takes = sorted(by_content[content])
        rng.shuffle(takes)
        n_val = max(1, round(len(takes) * VAL_FRACTION)) if len(takes) > 2 else 0
        for i, t in enumerate(takes):
            split[t] = "val" if i < n_val else "train"
    return split


def blend_concat(parts: list, transition: int = TRANSITION) -> tuple[np.ndarray, list]:
    """Joins feature sequences with a linear cross-fade; returns features and segment ranges.

    The 263-d features are local (velocities and root-relative positions), so concatenation keeps
    the trajectory continuous; the cross-fade removes the pose jump at each junction.
    """
    out = parts[0].copy()
    ranges = [[0, len(out)]]
    for p in parts[1:]:
        k = min(transition, len(out) // 4, len(p) // 4)
        w = np.linspace(0, 1, k + 2)[1:-1, None] if k else np.zeros((0, 1))
        mixed = (1 - w) * out[len(out) - k :] + w * p[:k]
        mixed[:, 259:] = np.round(mixed[:, 259:])
        start = len(out) - k
        out = np.concatenate([out[: len(out) - k], mixed, p[k:]])
        ranges[-1][1] = start + k // 2
        ranges.append([start + k // 2, len(out)])
    return out, ranges


RARE_TAKES = 3  # contents with fewer takes are cut into windows, split by time into train/val
WINDOW, WINDOW_STRIDE = 100, 20  # frames (5 s, 1 s) of the windows cut from rare long takes
RARE_VAL_SHARE = 0.25  # the last quarter of a rare take's frames is its validation part
IDLE_WINDOW_SHARE = 0.5  # a rare take's window with more quiet frames than this is idle, not its action
QUIET_SPEED = 0.35  # m/s: every joint slower than this counts as standing still
QUIET_MIN = 16  # frames of stillness needed to make a "stand" clip
STAND_FRAMES = (60, 140)  # stand clips are extended to this many frames by playing back and forth
LOCOMOTION = ("walk", "run", "dash", "walk-back", "walk-left", "walk-right", "walk-turn-left", "walk-turn-right")


def word_piece_counter():
    """text -> number of MiniLM word pieces (the training text encoder's tokenizer), or None when
    the tokenizer is not installed (captions then get the stricter word-count bound)."""
    try:
        from training.model.text_encoders import load_reference_tokenizer

        tokenizer = load_reference_tokenizer()
    except Exception:  # noqa: BLE001 - optional: the build works without transformers
        return None
    return lambda text: len(tokenizer(text, add_special_tokens=False)["input_ids"])


def quiet_runs(joints: np.ndarray, min_len: int = QUIET_MIN) -> list:
    """[start, end) frame ranges of standing still: every joint slower than QUIET_SPEED, both arms
    down and the body upright. Stillness alone is not enough: a raise holds the arms up and a bow
    holds the torso down for a second or more, and "stands still" must not teach either pose."""
    speed = np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(-1) * TARGET_FPS
    arms_down = np.maximum(joints[:, 20, 1] - joints[:, 16, 1], joints[:, 21, 1] - joints[:, 17, 1]) < -0.3
    head = joints[:, 15, 1] - joints[:, 0, 1]
    upright = head > head.max() - 0.08
    quiet = np.concatenate([(speed < QUIET_SPEED) & arms_down[1:] & upright[1:], [False]])
    runs, start = [], None
    for i, q in enumerate(quiet):
        if q and start is None:
            start = i
        elif not q and start is not None:
            if i - start >= min_len:
                runs.append((start, i))
            start = None
    return runs


def ping_pong(joints: np.ndarray, frames: int) -> np.ndarray:
    """Extends a still segment to `frames` by playing it forward and back (no jump at the turns)."""
    cycle = np.concatenate([joints, joints[-2:0:-1]]) if len(joints) > 2 else joints
    reps = int(np.ceil(frames / len(cycle)))
    return np.concatenate([cycle] * reps)[:frames]


def windows(length: int, size: int, stride: int) -> list:
    if length <= size:
        return [(0, length)]
    starts = list(range(0, length - size + 1, stride))
    if starts[-1] != length - size:
        starts.append(length - size)
    return [(a, a + size) for a in starts]


def build(source: pathlib.Path, out_root: pathlib.Path, n_compositions: int = 3000, seed: int = 0,
          n_stops: int = 900) -> pathlib.Path:  # fmt: skip
    from tqdm import tqdm

    from training.data import describe

    cap.set_length_check(word_piece_counter())
    # A pack (training/data/pack.py) holds the clips' joints already read and resampled; its
    # joints are rounded to 0.1 mm, so its build gets a folder of its own.
    packed = pack.is_pack(source)
    clips = pack.read_clips(source) if packed else list_clips(locate_datasets(source, out_root))
    key = hashlib.sha1(
        (VERSION + "|" + str(n_compositions) + "|" + str(n_stops) + "|" + str(seed) + "|"
         + "|".join(c["take"] for c in clips) + ("|packed" if packed else "")).encode()
    ).hexdigest()[:12]  # fmt: skip
    out = out_root / f"{VERSION}-{key}"
    if (out / "index.json").exists():
        print(f"dataset up to date: {out}")
        return out
    out.mkdir(parents=True, exist_ok=True)
    split = split_takes(clips, seed)
    takes_per_content = {}
    for c in clips:
        takes_per_content[c["content"]] = takes_per_content.get(c["content"], 0) + 1
    rng = random.Random(seed)
    items, chunks, offset = [], [], 0

    def add(features, **fields):
        nonlocal offset
        items.append({"start": offset, "length": len(features), **fields})
        chunks.append(features.astype(np.float32))
        offset += len(features)

    # Pass 1: features and measured facts of every single motion (takes, windows, stands).
    pending = []  # (features, fields without captions, facts)
    for clip in tqdm(clips, desc="clips", unit="clip", file=sys.stdout):
        if "joints" in clip:
            joints = clip["joints"]
        else:
            joints = resample(bandai_to_smpl(parse_bvh(clip["path"])), SOURCE_FPS, TARGET_FPS)
        if len(joints) < MIN_FRAMES + 1:
            continue
        rare = takes_per_content[clip["content"]] < RARE_TAKES
        for mirrored in (False, True):
            j = skeleton.mirror_joints(joints) if mirrored else joints
            content = cap.mirror_content(clip["content"]) if mirrored else clip["content"]
            base_id = clip["take"] + ("_M" if mirrored else "")
            common = {"take": clip["take"], "style": clip["style"], "mirrored": mirrored}
            if rare:
                # One long take of kicks or punches: windows, each with its own facts (which foot
                # kicks), the last quarter kept for validation. A window that is mostly the
                # performer standing before or after the action is left out: captioned as the
                # action it taught "dances" as standing still on some seeds (the dance takes open
                # with 9 s of waiting). Its quiet frames become stand clips below, as elsewhere.
                # It still draws its captions (pass 2), so every other clip keeps the captions of
                # the previous build: the probe's sentences stay unseen.
                cut = int(len(j) * (1 - RARE_VAL_SHARE))
                quiet = np.zeros(len(j), bool)
                for qa, qb in quiet_runs(j):
                    quiet[qa:qb] = True
                for part, (lo, hi) in (("train", (0, cut)), ("val", (cut, len(j)))):
                    for a, b in windows(hi - lo, WINDOW, WINDOW_STRIDE):
                        if b - a < MIN_FRAMES + 1:
                            continue
                        idle = bool(quiet[lo + a : lo + b].mean() > IDLE_WINDOW_SHARE)
                        feats = skeleton.joints_to_features(j[lo + a : lo + b])
                        facts = describe.describe(skeleton.features_to_joints(feats), content)
                        pending.append((feats, dict(common, id=f"{base_id}_w{lo + a:04d}", split=part,
                                                    content=content, group=content, idle=idle), facts))  # fmt: skip
            else:
                feats = skeleton.joints_to_features(j)
                facts = describe.describe(skeleton.features_to_joints(feats), content)
                pending.append((feats, dict(common, id=base_id, split=split[clip["take"]], content=content,
                                            group=content), facts))  # fmt: skip
            # Standing still: the quiet stretches before and after a gesture.
            for k, (a, b) in enumerate(quiet_runs(j)):
                n = rng.randint(*STAND_FRAMES)
                part = split[clip["take"]] if not rare else ("val" if a >= len(j) * (1 - RARE_VAL_SHARE) else "train")
                feats = skeleton.joints_to_features(ping_pong(j[a:b], n + 1))
                pending.append((feats, dict(common, id=f"{base_id}_s{k}", split=part, content="stand",
                                            group="stand"), {"speed": 0.0}))  # fmt: skip

    # Pace: clearly slower or faster than the content's median speed (locomotion only).
    speeds = {}
    for _, fields, facts in pending:
        if fields["content"] in LOCOMOTION:
            speeds.setdefault(fields["content"], []).append(facts["speed"])
    median = {c: float(np.median(v)) for c, v in speeds.items()}
    singles = []
    for feats, fields, facts in pending:
        if fields["content"] in median:
            ratio = facts["speed"] / median[fields["content"]]
            facts["pace"] = "slow" if ratio < 0.75 else "fast" if ratio > 1.3 else None
        count = 12 if fields["group"] != "stand" else 8
        texts = cap.clip_captions(fields["content"], fields["style"], rng, count=count, facts=facts)
        if fields["group"] != "stand":  # "A person raises both hands." (captions.plain_captions)
            texts += [t for t in cap.plain_captions(fields["content"], fields["id"], facts) if t not in texts]
        if fields["group"] == "stand":  # "A person." means standing still (captions.py)
            texts += cap.bare_subject_captions(fields["id"])
        if fields.pop("idle", False):
            continue
        add(feats, **fields, captions=texts, facts=facts,
            segments=[{"start": 0, "end": len(feats), "content": fields["content"]}])  # fmt: skip
        singles.append((len(items) - 1, feats))

    # Compositions: two or three short clips of one style, within one split.
    pool = {}
    for idx, feats in singles:
        it = items[idx]
        if MIN_FRAMES <= len(feats) <= 90 and it["content"] != "stand":
            pool.setdefault((it["split"], it["style"]), []).append((idx, feats))
    keys = sorted(k for k, v in pool.items() if len(v) >= 3)
    val_share = VAL_FRACTION
    for n in tqdm(range(n_compositions), desc="compositions", unit="motion", file=sys.stdout):
        want_split = "val" if n < n_compositions * val_share else "train"
        candidates = [k for k in keys if k[0] == want_split]
        if not candidates:
            continue
        k = rng.choice(candidates)
        count = 2 if rng.random() < 0.7 else 3
        chosen = []
        for _ in range(20):
            chosen = rng.sample(pool[k], count)
            if sum(len(f) for _, f in chosen) <= MAX_FRAMES and len({items[i]["content"] for i, _ in chosen}) == count:
                break
        else:
            continue
        feats, ranges = blend_concat([f for _, f in chosen])
        contents = [items[i]["content"] for i, _ in chosen]
        add(feats, id=f"comp{n:05d}", take="+".join(items[i]["id"] for i, _ in chosen), split=want_split,
            content="+".join(contents), style=k[1], mirrored=False, group="composition",
            captions=cap.composition_captions(contents, k[1], rng, facts=[items[i]["facts"] for i, _ in chosen]),
            segments=[{"start": a, "end": b, "content": c} for (a, b), c in zip(ranges, contents)])  # fmt: skip

    # Stops and starts: a locomotion crop of a few steps, then standing (or standing, then going).
    moving = {}
    stands = {}
    for idx, feats in singles:
        it = items[idx]
        if it["content"] in LOCOMOTION:
            moving.setdefault(it["split"], []).append((idx, feats))
        elif it["content"] == "stand":
            stands.setdefault(it["split"], []).append((idx, feats))
    for n in tqdm(range(n_stops), desc="stops", unit="motion", file=sys.stdout):
        want_split = "val" if n < n_stops * val_share else "train"
        if not moving.get(want_split) or not stands.get(want_split):
            continue
        i_move, f_move = rng.choice(moving[want_split])
        i_stand, f_stand = rng.choice(stands[want_split])
        length = rng.randint(30, min(90, len(f_move) - 1))
        a = rng.randint(1, len(f_move) - length)
        crop = f_move[a : a + length]
        still = f_stand[: rng.randint(40, min(len(f_stand), 80))]
        starts = rng.random() < 0.3
        parts = [still, crop] if starts else [crop, still]
        feats, ranges = blend_concat(parts, transition=12)
        content = items[i_move]["content"]
        steps = describe.foot_strikes(skeleton.features_to_joints(crop))
        style = items[i_move]["style"]
        seg_contents = ["stand", content] if starts else [content, "stand"]
        add(feats, id=f"stop{n:05d}", take=items[i_move]["id"] + "+" + items[i_stand]["id"], split=want_split,
            content="+".join(seg_contents), style=style, mirrored=False, group="stop", facts={"steps": steps},
            captions=cap.stop_captions(content, steps, style, rng, starts=starts),
            segments=[{"start": a, "end": b, "content": c} for (a, b), c in zip(ranges, seg_contents)])  # fmt: skip

    features = np.concatenate(chunks)
    train_rows = np.concatenate(
        [features[it["start"] : it["start"] + it["length"]] for it in items if it["split"] == "train"]
    )
    mean, std = skeleton.normalisation_stats(train_rows)
    np.save(out / "features.npy", features)
    np.save(out / "mean.npy", mean)
    np.save(out / "std.npy", std)
    (out / "index.json").write_text(json.dumps({"version": VERSION, "fps": TARGET_FPS, "items": items}, indent=0))
    n_train = sum(it["split"] == "train" for it in items)
    groups = {}
    for it in items:
        groups[it["group"]] = groups.get(it["group"], 0) + 1
    print(f"wrote {out}: {len(items)} motions ({n_train} train), {len(features)} frames; per group: {groups}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", type=pathlib.Path, default=default_source())
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(".cache/dataset"))
    parser.add_argument("--compositions", type=int, default=3000)
    parser.add_argument("--stops", type=int, default=900, help="locomotion-then-stand motions")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    build(args.source, args.out, args.compositions, args.seed, args.stops)


if __name__ == "__main__":
    main()
