"""Blends two exported models of the same architecture weight by weight (robust fine-tuning by
weight-space interpolation: a fine-tune and the model it started from lie in one basin, and points
between them often keep what each does well).

    python -m training.interpolate --base models/motionclr-default.safetensors \
        --tuned models/candidates/motionclr-lang-bn5-step1200.safetensors --alpha 0.5 --out M \
        [--vocabulary .cache/dataset]

Every weight becomes (1 - alpha) * base + alpha * tuned, computed in float32 and written in the
tuned file's dtype. The feature normalisation (meta.mean, meta.std) and the metadata are the tuned
file's: it is the model trained on the newer data, and the base is its ancestor, so the tuned
weights carry the adaptation to those statistics. The file records the blend in its metadata
("interpolated_from"). --vocabulary writes the training captions' vocabulary as training/export.py
does.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import torch

from training.model.io import DTYPES, export_model, load_exported


def interpolate(base: pathlib.Path, tuned: pathlib.Path, alpha: float):
    """Returns (model, mean, std, metadata) of the blend; raises ValueError for files that do not match."""
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be within [0, 1], got {alpha}")
    model_b, _, _, _ = load_exported(base)
    model_t, mean, std, meta = load_exported(tuned)
    if model_b.cfg.to_json() != model_t.cfg.to_json():
        raise ValueError(f"{base} and {tuned} have different configs; only one architecture can be blended")
    sb, st = model_b.state_dict(), model_t.state_dict()
    blended = {k: torch.lerp(sb[k].float(), st[k].float(), alpha) for k in st}
    model_t.load_state_dict(blended)
    meta = {k: v for k, v in meta.items() if k not in ("format", "config", "known_actions")}
    meta["interpolated_from"] = json.dumps({"base": base.name, "tuned": tuned.name, "alpha": alpha})
    return model_t, mean, std, meta


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", required=True, type=pathlib.Path, help="the model the fine-tune started from")
    parser.add_argument("--tuned", required=True, type=pathlib.Path, help="the fine-tuned model")
    parser.add_argument("--alpha", required=True, type=float, help="0 = base, 1 = tuned")
    parser.add_argument("--out", required=True, type=pathlib.Path)
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="f16")
    parser.add_argument("--vocabulary", type=pathlib.Path, metavar="DATASET",
                        help="write the vocabulary of this dataset's training captions (training/coverage.py)")  # fmt: skip
    args = parser.parse_args(argv)
    model, mean, std, meta = interpolate(args.base, args.tuned, args.alpha)
    vocabulary = None
    if args.vocabulary is not None:
        from training.coverage import make_vocabulary, print_calibration

        embeddings, vocab_json, cal, _ = make_vocabulary(args.vocabulary)
        print_calibration(cal)
        vocabulary = (embeddings, vocab_json)
    export_model(model, args.out, mean, std, args.dtype, meta, vocabulary)
    print(
        f"wrote {args.out} (alpha {args.alpha}: {1 - args.alpha:g} x {args.base.name} + {args.alpha:g} x {args.tuned.name})"
    )


if __name__ == "__main__":
    main()
