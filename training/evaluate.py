"""Evaluates a text-to-motion model with our evaluator (docs/evaluation.md).

    python -m training.evaluate --model M.safetensors [--data DIR] [--max-clips 256] [--threads 2]

--data DIR: a folder laid out like the extracted shared archive
(DIR/.../Bandai-Namco-Research-Motiondataset-N/{data,cfg}); its BVH clips are converted with the
training pipeline and captioned with the training templates. Without --data the validation split
of our dataset cache is used (built first if needed; --dataset points at a built folder).

For every clip one motion is generated from its caption at the clip's evaluation length (length
capped at 196 frames, rounded down to a multiple of 4); clips of equal length are generated in
one call. Multimodality uses --mm-captions captions x --mm-repeats generations each.

Progress goes to stderr; stdout ends with one JSON line {"real": {...}, "generated": {...}}
(without "generated" under --real-only). "real" holds the same metrics for the real clips, the
ceiling: its fid is between two disjoint random halves of the real clips (the real-vs-real
scale), its multimodality is the spread among real clips that share a content+style label.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from training.eval.evaluation import run
from training.eval.model import DEFAULT_PATH

__all__ = ["build_parser", "main", "run"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=pathlib.Path, help="MotionCLR safetensors (required unless --real-only)")
    parser.add_argument("--data", type=pathlib.Path, default=None, help="folder laid out like the shared archive")
    parser.add_argument("--dataset", type=pathlib.Path, default=None, help="built dataset folder (without --data)")
    parser.add_argument("--evaluator", type=pathlib.Path, default=DEFAULT_PATH)
    parser.add_argument("--max-clips", type=int, default=256, help="seeded random subset; 0 = all")
    parser.add_argument("--mm-captions", type=int, default=10)
    parser.add_argument("--mm-repeats", type=int, default=10)
    parser.add_argument("--batch", type=int, default=32, help="R-precision batch size")
    parser.add_argument("--rp-repeats", type=int, default=10, help="random batchings averaged for R-precision")
    parser.add_argument("--diversity-pairs", type=int, default=300)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--sampler", default="dpmpp")
    parser.add_argument("--guidance", type=float, default=None, help="default: the model's default_guidance")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--backend", choices=["auto", "engine", "torch"], default="auto")
    parser.add_argument("--rows-per-call", type=int, default=32)
    parser.add_argument("--real-only", action="store_true", help="only the real-data ceiling (no model needed)")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="also write details as JSON here")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.real_only and args.model is None:
        parser.error("--model is required (or pass --real-only)")
    result = run(args)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
