"""Attention understanding on compositions with known segments (real validation motions).

    PYTHONPATH=build/python python -m training.eval.compositions --model models/motionclr-default.safetensors

Each validation composition of the dataset ("a person raises both hands, then runs straight
ahead, and then raises the right hand") stores the frame range of every segment. The real motion
is given to the engine as a reference row (forward-noised to every step's level, so the network
attends over it as over its own sample) with its caption, and the head-averaged attention maps are
captured:

- alignment: for each segment, the cross-attention curve of its verb over the clip; its active
  frames (>= 65 % of its maximum) against the segment's true range, as an IoU (paper Table 8 uses
  the same threshold against the motion's own activity; here the ground truth is the annotation);
- counting: the number of actions read from the self-attention map (motionclr.counting)
  against the number of segments, with a root-trajectory baseline that counts the peaks of the
  smoothed root speed (paper Fig. 12) beside it.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import sys

import numpy as np
from motionclr import counting

from training.data.captions import CONTENT_PHRASES
from training.eval.edit_effects import iou

VERBS = {phrase.split()[0] for phrases in CONTENT_PHRASES.values() for phrase in phrases}
REPO = pathlib.Path(__file__).resolve().parents[2]
CLAUSE_SPLIT = re.compile(r",\s*(?:and\s+)?then\s+", re.IGNORECASE)


def segment_verbs(caption: str) -> list[int | None]:
    """The word index (in the engine's word list order: words split on spaces and punctuation) of the
    first verb of every clause, or None where a clause has no known verb."""
    words = re.findall(r"[\w'-]+|[^\w\s]", caption.lower())
    clause, out, seen = 0, [], False
    boundaries = [m.end() for m in CLAUSE_SPLIT.finditer(caption)]
    pos = 0
    spans = []
    for w in words:  # character offsets of each word, to know its clause
        pos = caption.lower().find(w, pos)
        spans.append(pos)
        pos += len(w)
    for i, (w, start) in enumerate(zip(words, spans)):
        while clause < len(boundaries) and start >= boundaries[clause]:
            if not seen:
                out.append(None)
            clause, seen = clause + 1, False
        if not seen and w in VERBS:
            out.append(i)
            seen = True
    if not seen:
        out.append(None)
    return out


def peaks_1d(x: np.ndarray, prominence: float) -> int:
    """Local maxima standing `prominence` (relative to the range) above their neighbouring minima."""
    x = (x - x.min()) / max(np.ptp(x), 1e-9)
    count, i, n = 0, 1, len(x)
    while i < n - 1:
        if x[i] > x[i - 1] and x[i] >= x[i + 1]:
            left = x[: i + 1].min() if i else x[i]
            right = x[i:].min()
            if x[i] - max(left, right) >= prominence:
                count += 1
        i += 1
    return count


def smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    r = max(1, int(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return np.convolve(np.pad(x, r, mode="edge"), k / k.sum(), "valid")


def evaluate(engine, clips: list, threads: int = 2, seed: int = 0) -> dict:
    ious, counts = [], []
    for clip in clips:
        caption, feats, segments = clip["caption"], clip["features"], clip["segments"]
        frames = min(len(feats), engine.max_frames)
        if frames < engine.min_frames:
            continue
        out = engine.generate(caption, frames=frames, seed=seed, threads=threads, capture_attention=True,
                              reference_motions={0: feats[:frames]})  # fmt: skip
        maps = [m for m in out["attention"] if m["row"] == 0 and m["conditional"]]
        padded = max(m["map"].shape[0] for m in maps)
        words = out["tokens"][0]["words"]
        verbs = segment_verbs(caption)
        for seg, w in zip(segments, verbs):
            if w is None or w >= len(words) or seg["start"] >= frames:
                continue
            cross = [m["map"] for m in maps if m["kind"] == "cross"]
            act = counting.active(counting.word_curve(cross, words[w], frames, padded))
            truth = np.zeros(frames, bool)
            truth[seg["start"] : min(seg["end"], frames)] = True
            ious.append(iou(act, truth))
        self_map = counting.finest(out["attention"], "self", 0)[0][:frames, :frames]
        counted = counting.count(self_map, sigma=2.0, downsample=4)
        root = smooth(np.linalg.norm(np.diff(out["joints"][0][:, 0, [0, 2]], axis=0), axis=-1), 4.0)
        baseline = max(1, peaks_1d(root, 0.3))
        counts.append({"true": len(segments), "attention": int(counted), "root": int(baseline)})
    true = np.array([c["true"] for c in counts])
    att = np.array([c["attention"] for c in counts])
    root = np.array([c["root"] for c in counts])
    return {
        "clips": len(counts),
        "alignment_iou_mean": float(np.mean(ious)) if ious else float("nan"),
        "alignment_iou_median": float(np.median(ious)) if ious else float("nan"),
        "segments": len(ious),
        "count_error_rate_attention": float(np.mean(att != true)),
        "count_error_rate_root": float(np.mean(root != true)),
        "count_mae_attention": float(np.mean(np.abs(att - true))),
        "count_mae_root": float(np.mean(np.abs(root - true))),
    }


def load_val_compositions(max_clips: int, cache: pathlib.Path | None = None) -> list:
    """Validation compositions of the built dataset (python -m training.data.build_dataset)."""
    from training.data.build_dataset import VERSION

    if cache is None:  # the newest build under the default cache folder
        found = sorted((REPO / ".cache" / "dataset").glob(f"{VERSION}-*/index.json"), key=lambda f: f.stat().st_mtime)
        if not found:
            raise FileNotFoundError("no dataset built: run python -m training.data.build_dataset")
        cache = found[-1].parent
    root = pathlib.Path(cache)
    index = json.loads((root / "index.json").read_text())["items"]
    features = np.load(root / "features.npy", mmap_mode="r")
    out = []
    for it in index:
        if it["split"] != "val" or len(it.get("segments", [])) < 2 or it.get("mirrored"):
            continue
        feats = np.array(features[it["start"] : it["start"] + it["length"]], np.float32)
        out.append({"caption": it["captions"][0], "features": feats, "segments": it["segments"]})
        if len(out) >= max_clips:
            break
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="models/motionclr-default.safetensors")
    p.add_argument("--max-clips", type=int, default=64)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--cache", type=pathlib.Path, help="dataset folder (default: the newest under .cache/dataset)")
    p.add_argument("--json", type=pathlib.Path)
    a = p.parse_args(argv)
    import motionclr

    result = evaluate(motionclr.Engine(a.model), load_val_compositions(a.max_clips, a.cache), a.threads)
    text = json.dumps(result, indent=1)
    if a.json:
        a.json.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
