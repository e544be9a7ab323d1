"""Imports a motion-capture library (BVH on any humanoid skeleton) as a training dataset.

    python -m training.import_mocap --bvh DIR --captions FILE --out DATASET [--skeleton PRESET|FILE.json]
        [--name NAME] [--licence TEXT]

Per file: BVH forward kinematics, the joint map (training/data/mocap_skeleton.py: the add-on's
presets, else the hierarchy), units from the skeleton's size, the up axis turned to +Y, the frame
rate resampled to 20 fps, then the HumanML3D feature pipeline (target bone lengths, floor at 0,
facing +Z). Every clip is also mirrored with its captions' sides swapped. Clips longer than
196 frames are cut into windows (see `windows_for`). The output is the cached format the trainer
reads (features.npy, index.json, mean.npy, std.npy) plus report.json: clips, minutes, the
skeleton map per file and every rejected file or caption row with the reason.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import random
import sys

import numpy as np

from training.data import mocap_captions as mc
from training.data import mocap_skeleton as ms
from training.data import skeleton
from training.data.build_dataset import resample
from training.data.bvh import BvhError, parse_bvh, world_positions

VERSION = "mocap-v1"
TARGET_FPS = 20
MIN_FRAMES, MAX_FRAMES = 40, 196
WINDOW_STRIDE = 98  # windows of long clips overlap by half
VAL_FRACTION = 0.1


def load_clip(path: pathlib.Path, forced: dict | None) -> tuple[np.ndarray, dict]:
    """[T, 22, 3] joints in metres, Y up, at 20 fps, and what was found about the file."""
    motion = parse_bvh(path)
    pos = world_positions(motion)
    if not np.isfinite(pos).all():
        raise BvhError(path, 0, "forward kinematics gave non-finite positions")
    smap = ms.resolve(motion, pos[0], forced)
    joints = ms.to_joints(pos, motion.names, smap)
    rot, up = ms.up_rotation(joints)
    stature = ms.chain_stature(joints)
    unit, scale = ms.pick_unit(stature)
    joints = joints @ rot.T * scale
    fps = 1.0 / motion.frame_time
    joints = resample(joints, fps, TARGET_FPS)
    info = {
        "skeleton": smap.preset, "bone_map": smap.bone_map, "inferred": smap.inferred, "filled": smap.filled,
        "unit": unit, "up": up, "source_fps": round(fps, 3), "height_m": round(stature * scale, 3),
        "frames_20fps": len(joints), "seconds": round((len(joints) - 1) / TARGET_FPS, 2),
    }  # fmt: skip
    return joints, info


def windows_for(length: int) -> list:
    if length <= MAX_FRAMES:
        return [(0, length)]
    starts = list(range(0, length - MAX_FRAMES + 1, WINDOW_STRIDE))
    if starts[-1] != length - MAX_FRAMES:
        starts.append(length - MAX_FRAMES)
    return [(a, a + MAX_FRAMES) for a in starts]


def window_captions(rows: list, a: int, b: int, length: int, report: dict, name: str) -> list:
    """Captions for frames [a, b) of a clip of `length` frames.

    Timed rows apply where they cover most of the window. Untimed rows describe the whole file:
    a one-action description holds for every window; a description of several actions in order is
    spread over the file in equal shares (the only timing it carries is the order), and a window
    gets the actions whose share it mostly covers; a free sentence is kept only on windows that
    cover at least 3/4 of the file (it may describe things outside a shorter one)."""
    out = []
    for r in rows:
        if r["start"] is not None or r["end"] is not None:
            lo = int(round((r["start"] or 0.0) * TARGET_FPS))
            hi = int(round(r["end"] * TARGET_FPS)) if r["end"] is not None else length
            overlap = max(0, min(b, hi) - max(a, lo))
            if overlap >= 0.5 * (b - a) or overlap >= 0.5 * (hi - lo):
                out.append(r["text"])
            continue
        if mc.is_description(r["text"], r["source"]):
            actions, _ = mc.describe(r["text"])
            whole = (a, b) == (0, length)
            if len(actions) <= 1 or whole:
                out.extend(mc.description_sentences(r["text"]))
                continue
            n = len(actions)
            parts = r["text"].partition(" - ")
            context, body = (parts[0], parts[2]) if parts[1] else ("", r["text"])
            pieces = [p.strip() for p in body.split(",")]
            keep = []
            for k in range(n):
                lo, hi = k * length / n, (k + 1) * length / n
                if max(0.0, min(b, hi) - max(a, lo)) >= 0.5 * (hi - lo):
                    keep.append(pieces[k])
            if keep:
                text = (context + " - " if context else "") + ", ".join(keep)
                out.extend(mc.description_sentences(text))
        elif (b - a) >= 0.75 * length:
            out.append(r["text"])
        else:
            report.setdefault("notes", []).append(f"{name} frames {a}-{b}: sentence of line {r['line']} not used")
    return list(dict.fromkeys(out))


def import_library(bvh_dir: pathlib.Path, captions_path: pathlib.Path, out: pathlib.Path,
                   skeleton_opt: str | None = None, name: str | None = None, licence: str = "",
                   seed: int = 0, log=print) -> dict:  # fmt: skip
    forced = ms.load_skeleton_option(skeleton_opt)
    captions, rejected_rows = mc.read_captions(captions_path)
    files = sorted(p for p in pathlib.Path(bvh_dir).rglob("*") if p.suffix.lower() == ".bvh")
    if not files:
        raise FileNotFoundError(f"no .bvh files under {bvh_dir}")
    report = {"version": VERSION, "source": str(bvh_dir), "captions": str(captions_path), "files": {},
              "rejected_files": [], "rejected_rows": rejected_rows}  # fmt: skip
    clips = []
    for path in files:
        rows = captions.get(path.name)
        if not rows:
            report["rejected_files"].append({"file": str(path), "reason": "no caption row names this file"})
            continue
        try:
            joints, info = load_clip(path, forced)
        except (BvhError, ms.SkeletonError) as exc:
            report["rejected_files"].append({"file": str(path), "reason": str(exc)})
            log(f"rejected {exc}")
            continue
        if len(joints) < MIN_FRAMES + 1:
            report["rejected_files"].append(
                {"file": str(path), "reason": f"too short: {len(joints)} frames at 20 fps (need {MIN_FRAMES + 1})"}
            )
            continue
        report["files"][path.name] = info
        clips.append((path, joints, rows))
    for name_ in captions:
        if name_ not in {p.name for p in files}:
            rejected_rows.append({"where": f"{captions_path} ({name_})", "reason": "no BVH file of this name"})

    # Split by file (a file's windows and mirrors stay on one side), seeded.
    rng = random.Random(seed)
    order = [p.name for p, _, _ in clips]
    rng.shuffle(order)
    n_val = max(1, round(len(order) * VAL_FRACTION)) if len(order) >= 5 else 0
    val = set(order[:n_val])
    items, chunks, offset = [], [], 0
    for path, joints, rows in clips:
        for a, b in windows_for(len(joints)):
            texts = window_captions(rows, a, b, len(joints), report, path.name)
            if not texts:
                continue
            # Sampling group: the library and the window's first action ("cmu-iclone:jump"), so a
            # fine-tune can balance its draws per action rather than per window.
            group = f"{name or 'mocap'}:{mc.action_key(texts[0])}"
            for mirrored in (False, True):
                j = skeleton.mirror_joints(joints[a:b]) if mirrored else joints[a:b]
                feats = skeleton.joints_to_features(j).astype(np.float32)
                caps = [mc.mirror_text(t) for t in texts] if mirrored else texts
                content = path.stem
                items.append({
                    "start": offset, "length": len(feats), "id": f"{path.stem}_{a:04d}" + ("_M" if mirrored else ""),
                    "take": path.stem, "split": "val" if path.name in val else "train", "content": content,
                    "style": "", "mirrored": mirrored, "group": group, "captions": caps,
                    "segments": [{"start": 0, "end": len(feats), "content": content}], "facts": {},
                })  # fmt: skip
                chunks.append(feats)
                offset += len(feats)
    if not items:
        raise ValueError("nothing imported: every file was rejected (see the report)")
    out.mkdir(parents=True, exist_ok=True)
    features = np.concatenate(chunks)
    train = [features[it["start"] : it["start"] + it["length"]] for it in items if it["split"] == "train"]
    mean, std = skeleton.normalisation_stats(np.concatenate(train or [features]))
    np.save(out / "features.npy", features)
    np.save(out / "mean.npy", mean)
    np.save(out / "std.npy", std)
    meta = {"version": VERSION, "fps": TARGET_FPS, "name": name or out.name, "licence": licence, "items": items}
    (out / "index.json").write_text(json.dumps(meta, indent=0))
    heights = [f["height_m"] for f in report["files"].values()]
    report["summary"] = {
        "files_imported": len(report["files"]), "files_rejected": len(report["rejected_files"]),
        "rows_rejected": len(rejected_rows), "motions": len(items),
        "train_motions": sum(it["split"] == "train" for it in items),
        "minutes": round(sum(f["seconds"] for f in report["files"].values()) / 60, 2),
        "height_range_m": [min(heights), max(heights)] if heights else None,
        "skeletons": sorted({f["skeleton"] for f in report["files"].values()}),
    }  # fmt: skip
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bvh", type=pathlib.Path, required=True, help="folder of .bvh files (searched recursively)")
    parser.add_argument("--captions", type=pathlib.Path, required=True, help="TSV/CSV: file, text[, start, end]")
    parser.add_argument("--out", type=pathlib.Path, required=True, help="dataset folder to write")
    parser.add_argument("--skeleton", default=None, help="force a preset name (rigs/*.json) or a preset JSON file")
    parser.add_argument("--name", default=None, help="the library's name (sampling group, model card)")
    parser.add_argument("--licence", default="", help="the data's licence, for the model card")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rep = import_library(args.bvh, args.captions, args.out, args.skeleton, args.name, args.licence, args.seed)
    s = rep["summary"]
    print(f"imported {s['files_imported']} files ({s['minutes']} min) as {s['motions']} motions "
          f"({s['train_motions']} train); skeletons {s['skeletons']}; heights {s['height_range_m']} m")  # fmt: skip
    for f, info in rep["files"].items():
        print(f"  {f}: {info['skeleton']}, {info['unit']}, up {info['up']}, {info['source_fps']} fps, "
              f"{info['height_m']} m, {info['seconds']} s" + (f", filled {info['filled']}" if info["filled"] else ""))  # fmt: skip
    for r in rep["rejected_files"]:
        print(f"  rejected file {r['file']}: {r['reason']}")
    for r in rep["rejected_rows"]:
        print(f"  rejected row {r['where']}: {r['reason']}")
    print(f"report: {args.out / 'report.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
