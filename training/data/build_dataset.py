"""Builds the HumanML3D-format training set from the Bandai-Namco motion capture.

    python -m training.data.build_dataset [--source DIR_OR_TAR] [--out .cache/dataset]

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
from training.data import skeleton
from training.data.bvh import parse_bvh, world_positions

VERSION = "bn-v1"  # bump when the processing changes, so caches rebuild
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


def blend_concat(parts: list) -> tuple[np.ndarray, list]:
    """Joins feature sequences with a linear cross-fade; returns features and segment ranges.

    The 263-d features are local (velocities and root-relative positions), so concatenation keeps
    the trajectory continuous; the cross-fade removes the pose jump at each junction.
    """
    out = parts[0].copy()
    ranges = [[0, len(out)]]
    for p in parts[1:]:
        k = min(TRANSITION, len(out) // 4, len(p) // 4)
        w = np.linspace(0, 1, k + 2)[1:-1, None] if k else np.zeros((0, 1))
        mixed = (1 - w) * out[len(out) - k :] + w * p[:k]
        mixed[:, 259:] = np.round(mixed[:, 259:])
        start = len(out) - k
        out = np.concatenate([out[: len(out) - k], mixed, p[k:]])
        ranges[-1][1] = start + k // 2
        ranges.append([start + k // 2, len(out)])
    return out, ranges


def build(source: pathlib.Path, out_root: pathlib.Path, n_compositions: int = 3000, seed: int = 0) -> pathlib.Path:
    from tqdm import tqdm

    datasets = locate_datasets(source, out_root)
    clips = list_clips(datasets)
    key = hashlib.sha1(
        (VERSION + "|" + str(n_compositions) + "|" + str(seed) + "|" + "|".join(c["take"] for c in clips)).encode()
    ).hexdigest()[:12]
    out = out_root / f"{VERSION}-{key}"
    if (out / "index.json").exists():
        print(f"dataset up to date: {out}")
        return out
    out.mkdir(parents=True, exist_ok=True)
    split = split_takes(clips, seed)
    rng = random.Random(seed)
    items, chunks, offset = [], [], 0

    def add(features, **fields):
        nonlocal offset
        items.append({"start": offset, "length": len(features), **fields})
        chunks.append(features.astype(np.float32))
        offset += len(features)

    singles = []
    for clip in tqdm(clips, desc="clips", unit="clip", file=sys.stdout):
        joints = resample(bandai_to_smpl(parse_bvh(clip["path"])), SOURCE_FPS, TARGET_FPS)
        if len(joints) < MIN_FRAMES + 1:
            continue
        for mirrored in (False, True):
            j = skeleton.mirror_joints(joints) if mirrored else joints
            feats = skeleton.joints_to_features(j)
            content = cap.mirror_content(clip["content"]) if mirrored else clip["content"]
            texts = cap.clip_captions(content, clip["style"], rng)
            item_id = clip["take"] + ("_M" if mirrored else "")
            add(feats, id=item_id, take=clip["take"], split=split[clip["take"]], content=content,
                style=clip["style"], mirrored=mirrored, captions=texts,
                segments=[{"start": 0, "end": len(feats), "content": content}])  # fmt: skip
            singles.append((len(items) - 1, feats))

    # Compositions: two or three short clips of one style, within one split.
    pool = {}
    for idx, feats in singles:
        it = items[idx]
        if MIN_FRAMES <= len(feats) <= 90:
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
            content="+".join(contents), style=k[1], mirrored=False,
            captions=cap.composition_captions(contents, k[1], rng),
            segments=[{"start": a, "end": b, "content": c} for (a, b), c in zip(ranges, contents)])  # fmt: skip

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
    print(f"wrote {out}: {len(items)} motions ({n_train} train), {len(features)} frames")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", type=pathlib.Path, default=default_source())
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(".cache/dataset"))
    parser.add_argument("--compositions", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    build(args.source, args.out, args.compositions, args.seed)


if __name__ == "__main__":
    main()
