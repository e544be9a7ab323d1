"""Evaluation clips: motions with their captions and labels, from our cache or from raw BVH folders.

A clip is judged at `eval_length` frames (its length capped at 196 and rounded down to a
multiple of 4); longer clips are cut to their centre window, so real and generated motions
always have the same length. One caption per clip is chosen with a seeded generator, so runs
are repeatable.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import random
import sys

import numpy as np

from training.eval.model import eval_length


@dataclasses.dataclass
class Clip:
    id: str
    features: np.ndarray  # de-normalised [T, 263], already cut to eval_length
    caption: str  # the caption the clip is evaluated (and generated) with
    captions: list  # every caption of the clip
    content: str
    style: str

    @property
    def label(self) -> str:
        """Clips with equal labels get captions from the same phrase pool (near-duplicates)."""
        return f"{self.content}|{self.style}"


def centre_crop(features: np.ndarray, frames: int) -> np.ndarray:
    start = (len(features) - frames) // 2
    return np.asarray(features[start : start + frames], np.float32)


def cache_clips(root: pathlib.Path, split: str = "val", seed: int = 0, with_compositions: bool = True) -> list:
    """Clips of one split of a dataset built by training.data.build_dataset."""
    root = pathlib.Path(root)
    items = json.loads((root / "index.json").read_text())["items"]
    features = np.load(root / "features.npy", mmap_mode="r")
    rng = random.Random(seed)
    out = []
    for it in items:
        if it["split"] != split or (not with_compositions and it["id"].startswith("comp")):
            continue
        n = eval_length(it["length"])
        caption = rng.choice(it["captions"])  # drawn for every item so the choice is stable under filters
        if n < 40:
            continue
        feats = centre_crop(features[it["start"] : it["start"] + it["length"]], n)
        out.append(Clip(it["id"], feats, caption, list(it["captions"]), it["content"], it["style"]))
    return out


def folder_clips(source: pathlib.Path, max_clips: int = 0, seed: int = 0, cache: pathlib.Path | None = None) -> list:
    """Clips from a folder laid out like the shared archive: */Bandai-Namco-Research-Motiondataset-N/{data,cfg}.

    Runs the training pipeline on each BVH (SMPL mapping, 20 fps, HumanML3D features; no
    mirroring) and writes captions with the training templates. When max_clips > 0 a seeded
    random subset is chosen before any BVH is parsed, which keeps large folders cheap.
    """
    from training.data import build_dataset as bd
    from training.data import captions as cap
    from training.data import skeleton
    from training.data.bvh import parse_bvh

    dirs = bd.locate_datasets(pathlib.Path(source), pathlib.Path(cache or ".cache/eval"))
    listed = bd.list_clips(dirs)
    known = [c for c in listed if c["content"] in cap.CONTENT_PHRASES]
    if len(known) < len(listed):
        print(f"skipping {len(listed) - len(known)} clips with content labels that have no captions", file=sys.stderr)
    rng = random.Random(seed)
    order = list(range(len(known)))
    rng.shuffle(order)
    out = []
    for i in order:
        c = known[i]
        joints = bd.resample(bd.bandai_to_smpl(parse_bvh(c["path"])), bd.SOURCE_FPS, bd.TARGET_FPS)
        if len(joints) < bd.MIN_FRAMES + 1:
            continue
        feats = skeleton.joints_to_features(joints)
        # A string seed per take: the captions of a clip do not depend on which other clips are chosen.
        texts = cap.clip_captions(c["content"], c["style"], random.Random(f"{seed}:{c['take']}"))
        n = eval_length(len(feats))
        out.append(Clip(c["take"], centre_crop(feats, n), random.Random(f"{seed}:{c['take']}:pick").choice(texts),
                        texts, c["content"], c["style"]))  # fmt: skip
        if max_clips and len(out) >= max_clips:
            break
    return out


def subset(clips: list, max_clips: int, seed: int = 0) -> list:
    """A seeded random subset of at most max_clips clips (all when max_clips <= 0), in a stable order."""
    if max_clips <= 0 or len(clips) <= max_clips:
        return list(clips)
    idx = sorted(random.Random(seed).sample(range(len(clips)), max_clips))
    return [clips[i] for i in idx]


def label_report(clips: list, batch: int = 32) -> dict:
    """How much caption sharing there is: near-duplicate captions limit the achievable R-precision.

    `rows_with_twin_in_batch` is the expected share of rows whose random batch of `batch`
    contains another clip with the same content+style label (so a caption from the same phrase
    pool competes with the true one).
    """
    labels = [c.label for c in clips]
    counts = {}
    for lb in labels:
        counts[lb] = counts.get(lb, 0) + 1
    n = len(clips)
    size = min(batch, n)
    twin = 0.0
    for k in counts.values():
        # P(at least one of the other k-1 same-label clips among the size-1 batch mates)
        p_none = 1.0
        for j in range(size - 1):
            p_none *= max(0.0, (n - k - j) / max(1, n - 1 - j))
        twin += k * (1.0 - p_none)
    return {
        "clips": n,
        "distinct_labels": len(counts),
        "distinct_captions": len({c.caption for c in clips}),
        "clips_sharing_label": int(sum(k for k in counts.values() if k > 1)),
        "rows_with_twin_in_batch": round(twin / max(1, n), 4),
    }


def extract_sample(source: pathlib.Path, out: pathlib.Path, max_clips: int) -> pathlib.Path:
    """A small folder laid out like the archive: every cfg/ folder and the first max_clips clips.

    `source` is the archive (.tar.xz) or an extracted copy. The archive lists the label files
    and then the clips of dataset 1 first, so streaming stops after a few megabytes; this is what
    lets tests and quick evaluation runs use real data without extracting half a gigabyte.
    Returns `out`.
    """
    import shutil
    import tarfile

    source, out = pathlib.Path(source), pathlib.Path(out)
    if source.is_dir():
        dirs = sorted(p for p in source.rglob("Bandai-Namco-Research-Motiondataset-*") if (p / "cfg").is_dir())
        taken = 0
        for d in dirs:
            shutil.copytree(d / "cfg", out / d.name / "cfg", dirs_exist_ok=True)
            for bvh in sorted((d / "data").glob("*.bvh")):
                if taken >= max_clips:
                    break
                (out / d.name / "data").mkdir(parents=True, exist_ok=True)
                for f in (bvh, bvh.with_suffix(".json")):
                    shutil.copyfile(f, out / d.name / "data" / f.name)
                taken += 1
        return out
    wanted: set = set()
    with tarfile.open(source, "r|*") as tar:  # a stream: members are read in archive order, once
        for member in tar:
            parts = pathlib.PurePosixPath(member.name).parts
            if not member.isfile() or len(parts) < 3:
                continue
            folder = next((p for p in parts if p.startswith("Bandai-Namco-Research-Motiondataset-")), None)
            if folder is None:
                continue
            stem = pathlib.PurePosixPath(member.name).stem
            if parts[-2] == "cfg":
                pass
            elif parts[-2] == "data" and (stem in wanted or len(wanted) < max_clips):
                wanted.add(stem)
            elif parts[-2] == "data" and len(wanted) >= max_clips:
                break  # every wanted clip has both files: BVH and JSON are adjacent in the archive
            else:
                continue
            target = out / folder / parts[-2] / parts[-1]
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(tar.extractfile(member).read())
    return out
