"""Writes the seed inputs for fuzz_edit_plan into corpus/edit_plan/.

Each seed is four bytes of run shape (prompts, frames, steps, levels/guidance; see the harness)
followed by a plan's JSON: one valid plan per edit kind and mode, and near misses of the checks
(reversed ranges, windows past the clip, float overflow, deep nesting, unknown knobs).
Run: python native/fuzz/corpus/gen_edit_plan_seeds.py
"""

import json
import pathlib

SHAPE = bytes([2, 100, 10, 2 | 4])  # 3 prompts, 120 frames, 1+10 steps, 3 levels, guided


def plan(edits, mode="clean"):
    return json.dumps({"mode": mode, "edits": edits}, separators=(",", ":"))


SEEDS = {
    "emphasize": plan([{"type": "emphasize", "word": "waves", "weight": 0.3, "occurrence": 0}]),
    "emphasize_window_anchor": plan(
        [{"type": "emphasize", "word": "hand", "weight": 0.2, "window": [0.25, 0.75], "anchor": 0, "rows": [1]}]
    ),
    "erase_phrase": plan([{"type": "erase", "word": "right hand", "frames": [10, None]}]),
    "ground_curve": plan([{"type": "ground", "word": "jumps", "curve": [0, 1, 0.5], "occurrence": -1}]),
    "replace": plan([{"type": "replace", "reference": 0, "row": 1, "word": "runs", "steps": [0, 3]}]),
    "shift_offset_segment": plan([{"type": "shift", "offset": -7, "frames": [5, 19], "noise": "own"}]),
    "shift_huge": plan([{"type": "shift", "offset": 1e300, "cross": False}]),
    "variations": plan([{"type": "variations", "example": 0, "chunk": 7, "chunk_unit": "clip", "seed": 3}]),
    "style": plan([{"type": "style", "reference": 0, "rows": [1, 2], "unconditional": True}]),
    "official_mix": plan(
        [
            {"type": "reweighting_attn", "idx": [1, 2]},
            {"type": "manipulation", "word_idx": 3, "steps_end": 3},
            {"type": "time_shift", "ratio": 0.25},
            {"type": "example_based", "chunk_size": 5, "temp_seed": 2},
            {"type": "erasing_motion", "idx": 2, "time_start": 0.2},
        ],
        mode="official",
    ),
    "bad_reversed_steps": plan([{"type": "emphasize", "word": "a", "weight": 1, "steps": [3, 1]}]),
    "bad_window_past_clip": plan([{"type": "erase", "word": "a", "frames": [500, 900]}]),
    "bad_float_overflow": plan([{"type": "emphasize", "word": "a", "weight": 1e300}]),
    "bad_number_overflow": '{"edits":[{"type":"emphasize","word":"a","weight":1e999}]}',
    "bad_deep": "[" * 200 + "]" * 200,
    "bad_deep_knob": '{"type":"emphasize","word":' + "[" * 100 + "]" * 100 + "}",
    "bad_unknown_knob": plan([{"type": "emphasize", "word": "a", "wieght": 1}]),
}


def main():
    out = pathlib.Path(__file__).resolve().parent / "edit_plan"
    out.mkdir(exist_ok=True)
    for name, text in SEEDS.items():
        (out / name).write_bytes(SHAPE + text.encode())


if __name__ == "__main__":
    main()
