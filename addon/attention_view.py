"""Attention maps of a take as Blender images, and the action count per verb.

The take is regenerated (same prompts, seed, sampler and edit plan, so the same motion) with
attention capture at the last denoising step. Maps of the finest layers (full canvas resolution)
are averaged: cross-attention gives a frames x words image (each word = the sum of its token
columns, its name written above its column: label_band), self-attention a frames x frames image.
Reading the maps (when each word acts, the action count per verb) is motionclr.counting's; this
module replays the take and writes images.
"""

import json

import bpy
import numpy as np

from . import native, pixel_text

CELL = 12  # image pixels per word column of the cross-attention image
LABEL_CHARS = 12  # longest word label written above its column (longer words are cut, ending in '.')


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


def label_band(words, cell=CELL):
    """RGBA rows [height, len(words) * cell, 4] that name each column of the cross-attention image:
    each word written upwards in its own column, light on dark, ending just above the map, so the
    image says which column is which word wherever it is opened or saved."""
    labels = [w if len(w) <= LABEL_CHARS else w[: LABEL_CHARS - 1] + "." for w in words]
    longest = max((len(w) for w in labels), default=0)
    height = max(1, pixel_text.ADVANCE * longest) + 2  # a pixel of margin above and below
    band = np.zeros((height, len(words) * cell, 4), dtype=np.float32)
    band[..., :3], band[..., 3] = 0.08, 1.0
    left = (cell - pixel_text.GLYPH_H) // 2
    for i, word in enumerate(labels):
        ink = pixel_text.render_vertical(word)
        top = height - 1 - ink.shape[0]
        cols = slice(i * cell + left, i * cell + left + ink.shape[1])
        band[top : top + ink.shape[0], cols, :3][ink] = 0.95
    return band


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
    """The maps, the words, each word's active frames and the counts of a captured run (no bpy):
    motionclr.counting.read of the take's row."""
    return native.load().counting.read(out, take.frames, take.row)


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
    cross_rgba = np.concatenate([label_band(a["words"]), cross_rgba])  # the words above their columns
    sm = a["self"] / max(1e-8, a["self"].max())
    cross_name, self_name = image_names(take)
    cross_img = _image(cross_name, cross_rgba)
    self_img = _image(self_name, _heat(sm))
    take["action_counts"] = json.dumps({"whole": a["whole"], "per_word": a["counts"]})
    take["attention_words"] = " | ".join(a["words"])
    take["word_activity"] = json.dumps(a["activity"])  # clip frames [begin, end) and strength per word
    return {"cross": cross_img.name, "self": self_img.name, "counts": a["counts"], "whole": a["whole"]}
