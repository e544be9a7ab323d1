"""Writes a small MotionCLR with random weights: lets the engine, CLI and add-on run before (or
without) a trained model. Its motions are noise-driven nonsense, and its metadata says so.

    python -m training.make_random_model --out build/random-model.safetensors
"""

import argparse
import dataclasses
import pathlib

import numpy as np
import torch

from training.model.io import export_model
from training.model.motionclr import MotionCLR, MotionCLRConfig, release_config


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=pathlib.Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--size",
        choices=("small", "release"),
        default="small",
        help="small: a fast plumbing model; release: the official U-Net (506.8 M parameters) with the MiniLM "
        "text path, for benchmarks and memory measurements",
    )
    a = p.parse_args()
    torch.manual_seed(a.seed)
    if a.size == "release":
        cfg = dataclasses.replace(release_config(), text_encoder="minilm", text_dim=384, max_tokens=32, dropout=0.0)
    else:
        cfg = MotionCLRConfig(base_dim=32, dim_mults=(1, 2), time_dim=64, text_latent_dim=64, text_ff=128, dropout=0.0)
    model = MotionCLR(cfg).eval()
    with torch.no_grad():  # the zero-initialised output layers would make every motion identical
        for p_ in model.parameters():
            if p_.abs().sum() == 0:
                p_.normal_(0, 0.02)
    export_model(
        model,
        a.out,
        np.zeros(263, np.float32),
        np.ones(263, np.float32) * 0.05,
        "f16",
        {"model_name": "random-weights (untrained; for plumbing tests only)"},
    )
    print(f"wrote {a.out} (random weights, not a trained model)")


if __name__ == "__main__":
    main()
