"""Writes a checkpoint laid out exactly like the released MotionCLR `latest.tar`, with random
weights, for testing the converter and the engine without the authors' file (spec section 2):

    OUT/model/latest.tar   torch.save({"encoder": state_dict, "opt_encoder": ..., "total_it": int}
                           [, "model_ema": state_dict]); the state_dict has the official 963 keys:
                           MotionCLR's 661 (with the `unet.time_mlp.0.pe` buffer) and CLIP
                           ViT-B/32's 302 under `clip_model.` (the visual tower included)
    OUT/meta/mean.npy, OUT/meta/std.npy   float64 [263]

    python -m training.make_official_checkpoint --out /tmp/official [--size release|small] [--ema]

`--size small` keeps the official key names and the full CLIP but shrinks the U-Net and text head
(cheap whole-run tests). Every parameter is random and non-zero (the reference zero-initialises
several layers, which would make a test compare zeros). The values mean nothing.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np
import torch

from training.model.clip_text import ClipTextTransformer
from training.model.motionclr import MotionCLR, MotionCLRConfig, release_config

VISUAL_WIDTH, VISUAL_LAYERS, VISUAL_PATCH, VISUAL_GRID, EMBED_DIM = 768, 12, 32, 7, 512
# Layers whose output is added to a residual stream (or is the network's output), and the gain
# they get. Random weights are much less well conditioned than trained ones, and how much a
# 10-step run amplifies float32 rounding depends on that gain, differently per size (measured,
# whole-run NMSE against float64): release 9e-9 at gain 1 but 6e-11 at 0.5; the small U-Net
# (4 channels per GroupNorm group) 8e-10 at gain 1 but 1e-3 at 0.5. Each size gets its
# well-conditioned gain, so parity tests measure the engine rather than the random network.
RESIDUAL_GAIN = {"release": 0.5, "small": 1.0}
RESIDUAL_OUTPUTS = (
    "blocks.1.block.weight",
    "ffn.linear2.weight",
    "attention.value.weight",
    "final_conv.weight",
    "residual_conv.weight",
)


def small_config() -> MotionCLRConfig:
    return MotionCLRConfig(
        base_dim=32,
        dim_mults=(1, 2),
        time_dim=32,
        text_latent_dim=32,
        text_ff=64,
        text_layers=2,
        text_encoder="clip",
        text_dim=512,
        max_tokens=77,
        dropout=0.0,
    )


def visual_shapes() -> dict[str, tuple]:
    """CLIP ViT-B/32's image tower (unused by MotionCLR but present in the checkpoint)."""
    w = VISUAL_WIDTH
    shapes = {
        "visual.class_embedding": (w,),
        "visual.positional_embedding": (VISUAL_GRID * VISUAL_GRID + 1, w),
        "visual.proj": (w, EMBED_DIM),
        "visual.conv1.weight": (w, 3, VISUAL_PATCH, VISUAL_PATCH),
        "visual.ln_pre.weight": (w,),
        "visual.ln_pre.bias": (w,),
        "visual.ln_post.weight": (w,),
        "visual.ln_post.bias": (w,),
    }
    for i in range(VISUAL_LAYERS):
        p = f"visual.transformer.resblocks.{i}."
        shapes.update(
            {
                p + "attn.in_proj_weight": (3 * w, w),
                p + "attn.in_proj_bias": (3 * w,),
                p + "attn.out_proj.weight": (w, w),
                p + "attn.out_proj.bias": (w,),
                p + "ln_1.weight": (w,),
                p + "ln_1.bias": (w,),
                p + "mlp.c_fc.weight": (4 * w, w),
                p + "mlp.c_fc.bias": (4 * w,),
                p + "mlp.c_proj.weight": (w, 4 * w),
                p + "mlp.c_proj.bias": (w,),
                p + "ln_2.weight": (w,),
                p + "ln_2.bias": (w,),
            }
        )
    return shapes


def random_like(name: str, shape: tuple, gen: torch.Generator, residual_gain: float = 1.0) -> torch.Tensor:
    noise = torch.randn(shape, generator=gen, dtype=torch.float32)
    if len(shape) <= 1:
        # Norm gains around 1, every bias (and norm bias) small but non-zero.
        return 1.0 + 0.2 * noise if name.endswith("weight") else 0.1 * noise
    if name.endswith("token_embedding.weight"):
        return 0.5 * noise
    if name.endswith("positional_embedding"):
        return 0.1 * noise
    fan_in = int(np.prod(shape[1:]))
    gain = residual_gain if name.endswith(RESIDUAL_OUTPUTS) else 1.0
    return noise * (gain * fan_in**-0.5)


def official_state_dict(cfg: MotionCLRConfig, seed: int = 0, residual_gain: float = 1.0) -> dict[str, torch.Tensor]:
    """Random weights under the official names: MotionCLR, then `clip_model.`."""
    gen = torch.Generator().manual_seed(seed)
    state = {}
    for name, value in MotionCLR(cfg).state_dict().items():
        # The sinusoidal table is a fixed buffer in the official model too: keep it exact.
        state[name] = (
            value.clone() if name == "unet.time_mlp.0.pe" else random_like(name, value.shape, gen, residual_gain)
        )
    clip = ClipTextTransformer().state_dict()
    clip_shapes = {k: tuple(v.shape) for k, v in clip.items()}
    clip_shapes.update(visual_shapes())
    for name, shape in clip_shapes.items():
        state["clip_model." + name] = (
            torch.tensor(4.6052) if name == "logit_scale" else random_like("clip_model." + name, shape, gen)
        )
    return state


def write(
    out: pathlib.Path, size: str = "release", seed: int = 0, ema: bool = False, ema_format: str = "plain"
) -> pathlib.Path:
    cfg = release_config() if size == "release" else small_config()
    state = official_state_dict(cfg, seed, RESIDUAL_GAIN[size])
    ckpt = {"encoder": state, "opt_encoder": {"state": {}, "param_groups": []}, "total_it": 50000}
    if ema:
        # A different set of weights, so a test can tell which one a loader picked.
        gen = torch.Generator().manual_seed(seed + 1)
        averaged = {
            k: v if k.startswith("clip_model.") or k.endswith(".pe") else v + 0.01 * torch.randn(v.shape, generator=gen)
            for k, v in state.items()
        }
        if ema_format == "averaged":  # torch.optim.swa_utils.AveragedModel's own state_dict
            averaged = {"module." + k: v for k, v in averaged.items()}
            averaged["n_averaged"] = torch.tensor(1562)
        ckpt["model_ema"] = averaged
    (out / "model").mkdir(parents=True, exist_ok=True)
    (out / "meta").mkdir(parents=True, exist_ok=True)
    path = out / "model" / "latest.tar"
    torch.save(ckpt, path)
    rng = np.random.default_rng(seed)
    np.save(out / "meta" / "mean.npy", rng.normal(size=cfg.input_feats) * 0.1)
    np.save(out / "meta" / "std.npy", 0.5 + rng.random(cfg.input_feats))
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=pathlib.Path, required=True, help="folder; gets model/latest.tar and meta/")
    p.add_argument("--size", choices=["release", "small"], default="release")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ema", action="store_true", help="also store a (different) model_ema entry")
    a = p.parse_args()
    path = write(a.out, a.size, a.seed, a.ema)
    print(f"wrote {path} ({path.stat().st_size / 1e9:.2f} GB, random weights, official layout)")


if __name__ == "__main__":
    main()
