"""Exports a training checkpoint to the safetensors file the native engine loads (the layout:
training/model/io.py).

Usage: python -m training.export --checkpoint runs/x/ckpt.pt --out models/m.safetensors [--dtype f16]
           [--vocabulary .cache/dataset] [--adapter-from 4 --adapter-actions kick,punch,...]

--adapter-from / --adapter-actions turn a grown model (training/grow.py) into one with an action
adapter: its FFN channels from that multiple on switch on only for prompts whose nearest known
action is listed, so every other prompt runs exactly the model it was grown from (docs/training.md,
"An action adapter"). The actions must be contents of the file's vocabulary, so --vocabulary is
needed with them.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import torch

from training.model.io import DTYPES, export_model
from training.model.motionclr import MotionCLR, MotionCLRConfig


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, type=pathlib.Path)
    parser.add_argument("--out", required=True, type=pathlib.Path)
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="f16")
    parser.add_argument("--raw", action="store_true", help="export the raw weights instead of the EMA copy")
    parser.add_argument("--default-guidance", type=float,
                        help="the guidance the engine uses for this model by default (metadata default_guidance); "
                        "default: the checkpoint's, from its training config's sampling.guidance")  # fmt: skip
    parser.add_argument("--vocabulary", type=pathlib.Path, metavar="DATASET",
                        help="write the vocabulary of this dataset's training captions (a bn-v2-* folder or the "
                        "cache folder above it) and calibrate its coverage threshold (training/coverage.py)")  # fmt: skip
    parser.add_argument("--adapter-from", type=int, default=0, metavar="MULT",
                        help="the FFN multiple the adapter channels start at (the grown-from model's ffn_mult)")  # fmt: skip
    parser.add_argument("--adapter-actions", default="", metavar="A,B,...",
                        help="vocabulary contents whose prompts switch the adapter on")  # fmt: skip
    args = parser.parse_args(argv)
    ckpt = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    cfg = MotionCLRConfig.from_dict(ckpt["config"])
    actions = tuple(a.strip() for a in args.adapter_actions.split(",") if a.strip())
    if args.adapter_from or actions:
        if args.vocabulary is None:
            parser.error("--adapter-from/--adapter-actions need --vocabulary (the adapter routes by its actions)")
        cfg.adapter_from, cfg.adapter_actions = args.adapter_from, actions
        try:
            cfg.check_adapter()
        except ValueError as e:
            parser.error(str(e))
    model = MotionCLR(cfg)
    key = "model" if args.raw or "ema" not in ckpt else "ema"
    model.load_state_dict(ckpt[key])
    meta = dict(ckpt.get("metadata") or {})  # the trainer puts the config's sampling.guidance there
    if args.default_guidance is not None:
        meta["default_guidance"] = args.default_guidance
    vocabulary = None
    if args.vocabulary is not None:
        from training.coverage import make_vocabulary, print_calibration

        embeddings, vocab_json, cal, _ = make_vocabulary(args.vocabulary)
        print_calibration(cal)
        known = {a["content"] for a in json.loads(vocab_json)["actions"]}
        if set(actions) - known:
            parser.error(
                f"--adapter-actions {sorted(set(actions) - known)} are not actions of the vocabulary ({sorted(known)})"
            )
        vocabulary = (embeddings, vocab_json)
    export_model(model, args.out, ckpt.get("mean"), ckpt.get("std"), args.dtype, meta, vocabulary)
    print(f"wrote {args.out} ({key} weights, {args.dtype})")


if __name__ == "__main__":
    main()
