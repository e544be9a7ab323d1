"""Attention maps of a take as Blender images, and the action count per verb.

The take is regenerated (same prompts, seed, sampler and edit plan, so the same motion) with
attention capture at the last denoising step. Maps of the finest layers (full canvas resolution)
are averaged: cross-attention gives a frames x words image (each word = the sum of its token
columns), self-attention a frames x frames image. Counting follows motionclr.count_actions on the
self map restricted to the frames where a word's attention is high (>= 65 % of its peak, the
alignment threshold of docs/editing.md).
"""

import json

import bpy
import numpy as np

from . import native

CELL = 12  # image pixels per word column of the cross-attention image
# Words that name no action, skipped by the per-verb count (a short list: there is no tagger).
_NOT_VERBS = {
    "a", "an", "the", "person", "man", "woman", "someone", "he", "she", "his", "her", "their", "and", "then",
    "with", "to", "of", "in", "on", "at", "while", "forward", "forwards", "backward", "backwards", "right", "left",
    "hand", "hands", "arm", "arms", "leg", "legs", "foot", "feet", "head", "slowly", "quickly", "up", "down",
    "around", "times", "twice", "once", "body", "it", "is",
}  # fmt: skip


def _fn(mc, name):
    """An engine function: re-exported by the package, or straight from the extension module."""
    return getattr(mc, name, None) or getattr(mc._motionclr, name)


def _finest(maps, kind, row):
    chosen = [m["map"] for m in maps if m["kind"] == kind and m["row"] == row and m["conditional"]]
    if not chosen:
        raise RuntimeError(f"the engine returned no {kind}-attention maps")
    size = max(m.shape[0] for m in chosen)
    return np.mean([m for m in chosen if m.shape[0] == size], axis=0), size


def word_matrix(cross, words, frames):
    """[frames, words]: each word's attention (sum over its token columns) per clip frame."""
    cols = [cross[:frames, w["token_begin"] : w["token_end"]].sum(axis=1) for w in words]
    return np.stack(cols, axis=1)


def _heat(values):
    v = np.clip(values, 0.0, 1.0)
    return np.stack([np.sqrt(v), v**1.5, 0.35 * (1.0 - v) + 0.2 * v, np.ones_like(v)], axis=-1)


def _image(name, rgba_rows_top_first):
    h, w = rgba_rows_top_first.shape[:2]
    img = bpy.data.images.get(name)
    if img is not None and (img.size[0] != w or img.size[1] != h):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(name, w, h, alpha=True)
    # Blender stores rows bottom first; frame 0 goes on top so the image reads like a score.
    img.pixels.foreach_set(np.ascontiguousarray(rgba_rows_top_first[::-1]).astype(np.float32).ravel())
    img.update()
    img.pack()
    img.use_fake_user = True
    return img


def request_for(engine, take, threads=0):
    """The engine request that replays the take with attention capture at its last step: the
    take's stored request with capture on (plain data: a worker thread may run it, as Generate's
    does)."""
    from .takes import take_request

    if take.get("style_action"):
        raise ValueError(
            f"take '{take.name}' was styled from the action '{take['style_action']}': its attention cannot be "
            "replayed; show the attention of its source take instead"
        )
    request = engine.request(take_request(take))
    return dict(request, threads=threads, capture_attention=True, capture_steps=[request["steps"] - 1])


def analyse_result(out, take):
    """The maps, the words, each word's active frames and the counts of a captured run (no bpy)."""
    mc = native.load()
    row = take.row
    cross, padded = _finest(out["attention"], "cross", row)
    self_map, _ = _finest(out["attention"], "self", row)
    frames = take.frames
    words = out["tokens"][row]["words"]
    wm = word_matrix(cross, words, frames)
    self_clip = self_map[:frames, :frames]
    counts, curves = {}, []
    for w in words:
        tokens = list(range(w["token_begin"], w["token_end"]))
        curves.append(np.asarray(_fn(mc, "word_attention_curve")(cross, tokens, frames, padded)))
    # When each word acts: the clip frames where its attention is at least 65 % of its own peak
    # (the alignment threshold of docs/editing.md); its strength relative to the strongest word.
    top = max((float(c.max()) for c in curves), default=0.0)
    activity = []
    for w, curve in zip(words, curves):
        peak = float(curve.max()) if curve.size else 0.0
        if peak <= 0 or not any(ch.isalnum() for ch in w["text"]):
            activity.append(None)
            continue
        on = np.flatnonzero(curve >= 0.65 * peak)
        activity.append([int(on[0]), int(on[-1]) + 1, peak / top if top > 0 else 0.0])
    for i, (w, curve) in enumerate(zip(words, curves)):
        text = w["text"].lower()
        if not text.isalpha() or text in _NOT_VERBS:
            continue
        active = np.flatnonzero(curve >= 0.65 * curve.max()) if curve.max() > 0 else np.arange(frames)
        if active.size < 4:
            active = np.arange(frames)
        span = self_clip[active[0] : active[-1] + 1, active[0] : active[-1] + 1]
        counts[f"{i}:{w['text']}"] = int(_fn(mc, "count_actions")(np.ascontiguousarray(span))["rounded"])
    whole = int(_fn(mc, "count_actions")(np.ascontiguousarray(self_clip))["rounded"])
    return {"words": [w["text"] for w in words], "word_matrix": wm, "self": self_clip, "counts": counts,
            "whole": whole, "activity": activity}  # fmt: skip


def analyse(engine, take, threads=0):
    """Regenerates the take with capture (in this thread) and analyses it."""
    return analyse_result(engine.run(request_for(engine, take, threads)), take)


def image_names(take):
    base = take.name[:50]
    return f"{base} | cross", f"{base} | self"


def show(engine, take, threads=0):
    return show_analysis(analyse(engine, take, threads), take)


def show_analysis(a, take):
    """Writes the images and the take's counts and word activity (main thread: bpy data)."""
    wm = a["word_matrix"]
    wm = wm / max(1e-8, wm.max())
    cross_rgba = np.repeat(_heat(wm), CELL, axis=1)  # [frames, words * CELL, 4]
    sm = a["self"] / max(1e-8, a["self"].max())
    cross_name, self_name = image_names(take)
    cross_img = _image(cross_name, cross_rgba)
    self_img = _image(self_name, _heat(sm))
    take["action_counts"] = json.dumps({"whole": a["whole"], "per_word": a["counts"]})
    take["attention_words"] = " | ".join(a["words"])
    take["word_activity"] = json.dumps(a["activity"])  # clip frames [begin, end) and strength per word
    return {"cross": cross_img.name, "self": self_img.name, "counts": a["counts"], "whole": a["whole"]}
