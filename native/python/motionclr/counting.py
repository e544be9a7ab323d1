"""Reading captured attention (engine.generate(..., capture_attention=True)["attention"]): when each
word acts, and how many times an action happens (counted on the self-attention map).

One threshold, ACTIVE: a word (or a motion) is active on the frames where its curve is at least 65 %
of its own peak, the alignment threshold of the paper and of docs/editing.md.
"""

import numpy as np

from ._motionclr import count_actions, word_attention_curve
from .words import is_word, may_be_action

ACTIVE = 0.65
MIN_SPAN = 4  # a word active on fewer frames is counted over the whole clip


def active(curve, threshold=ACTIVE):
    """Boolean mask of the frames where `curve` is at least `threshold` of its maximum."""
    curve = np.asarray(curve)
    return curve >= threshold * curve.max()


def finest(maps, kind, row=0):
    """The head-averaged map of the finest layers (full canvas resolution) of one row, averaged
    over those layers and the captured steps, and its size: ([size, size or tokens], size).
    `kind` is "cross" or "self"; only the conditional maps are read."""
    chosen = [m["map"] for m in maps if m["kind"] == kind and m["row"] == row and m["conditional"]]
    if not chosen:
        raise RuntimeError(f"the engine returned no {kind}-attention maps")
    size = max(m.shape[0] for m in chosen)
    return np.mean([m for m in chosen if m.shape[0] == size], axis=0), size


def word_matrix(cross, words, frames):
    """[frames, words]: each word's attention (sum over its token columns) per clip frame."""
    cols = [cross[:frames, w["token_begin"] : w["token_end"]].sum(axis=1) for w in words]
    return np.stack(cols, axis=1)


def word_curve(cross_maps, word, frames, padded=-1):
    """A word's attention per clip frame, averaged over cross maps (each resampled to the clip)."""
    tokens = list(range(word["token_begin"], word["token_end"]))
    curves = [np.asarray(word_attention_curve(m, tokens, frames, padded)) for m in cross_maps]
    return curves[0] if len(curves) == 1 else np.mean(curves, axis=0)


def word_activity(words, curves):
    """Per word: [first frame, end frame, strength] of its active frames (strength: its peak over
    the strongest word's), or None for punctuation and words without attention."""
    top = max((float(c.max()) for c in curves), default=0.0)
    out = []
    for w, curve in zip(words, curves):
        peak = float(curve.max()) if curve.size else 0.0
        if peak <= 0 or not is_word(w["text"]):
            out.append(None)
            continue
        on = np.flatnonzero(curve >= ACTIVE * peak)
        out.append([int(on[0]), int(on[-1]) + 1, peak / top if top > 0 else 0.0])
    return out


def count(self_map, **options):
    """The rounded action count of a self-attention map [T, T] (count_actions' options)."""
    return int(count_actions(np.ascontiguousarray(self_map), **options)["rounded"])


def count_per_word(self_clip, words, curves):
    """{"<index>:<word>": count} for the words that may name an action: the self map restricted to
    the frames where the word is active (the whole clip when that is under MIN_SPAN frames)."""
    frames = self_clip.shape[0]
    counts = {}
    for i, (w, curve) in enumerate(zip(words, curves)):
        if not may_be_action(w["text"]):
            continue
        on = np.flatnonzero(active(curve)) if curve.max() > 0 else np.arange(frames)
        if on.size < MIN_SPAN:
            on = np.arange(frames)
        counts[f"{i}:{w['text']}"] = count(self_clip[on[0] : on[-1] + 1, on[0] : on[-1] + 1])
    return counts


def activity_of(out, frames, row=0):
    """Each word's activity (word_activity) in one row of a run that captured cross-attention
    only: what Generate keeps on a take so that edits know where each word acts."""
    cross, padded = finest(out["attention"], "cross", row)
    words = out["tokens"][row]["words"]
    return word_activity(words, [word_curve([cross], w, frames, padded) for w in words])


def read(out, frames, row=0):
    """Everything the attention of one row of a captured run tells: the words, the word matrix
    [frames, words], the self map [frames, frames], each word's activity, the per-word counts and
    the count over the whole clip."""
    cross, padded = finest(out["attention"], "cross", row)
    self_map, _ = finest(out["attention"], "self", row)
    words = out["tokens"][row]["words"]
    self_clip = self_map[:frames, :frames]
    curves = [word_curve([cross], w, frames, padded) for w in words]
    return {"words": [w["text"] for w in words], "word_matrix": word_matrix(cross, words, frames), "self": self_clip,
            "counts": count_per_word(self_clip, words, curves), "whole": count(self_clip),
            "activity": word_activity(words, curves)}  # fmt: skip
