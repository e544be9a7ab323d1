"""Converts the authors' released MotionCLR checkpoint into the safetensors file the native
engine loads (spec section 2):

    python -m training.convert_official --checkpoint checkpoints/t2m/release/model/latest.tar \\
        --meta checkpoints/t2m/release/meta --out models/motionclr-official.safetensors [--fp16]

What goes in:
- the weights: `model_ema` when the checkpoint has it (plain or AveragedModel layout, unless
  --no-ema), else `encoder`; under their official names, minus the sinusoidal `pe` buffer (the
  engine regenerates it);
- CLIP's text transformer, from the checkpoint's `clip_model.` keys, kept under those names; the
  visual tower, `text_projection` and `logit_scale` are dropped (MotionCLR never uses them);
- meta/mean.npy and meta/std.npy as float32 `meta.mean` / `meta.std`;
- metadata: "format" = "motionclr", "config" (derived from the tensor shapes, text_encoder "clip"),
  "clip_text_config", "clip_bpe" (CLIP's merges, so the file tokenizes on its own),
  "clip_vocab_source" / "clip_vocab_sha256" (which vocabulary file that was), provenance and licence.
Anything that is not this architecture is refused with a message naming the first problems.
The checkpoint is memory-mapped, so its optimizer state is never read into memory.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import pathlib
import sys

import numpy as np
import torch

from training.model.clip_text import ClipTextTransformer, default_vocab_path
from training.model.motionclr import MotionCLR, MotionCLRConfig

CLIP_PREFIX = "clip_model."
PE_KEY = "unet.time_mlp.0.pe"
LICENSE = (
    "MotionCLR weights by IDEA Research, under the authors' licence: non-commercial use only "
    "(see the MotionCLR repository). Converted, not retrained."
)


class ConversionError(ValueError):
    """The input is not a released MotionCLR checkpoint (or its meta files are wrong)."""


def _problems(kind: str, names, limit: int = 5) -> str:
    names = sorted(names)
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return f"{kind}: {', '.join(names[:limit])}{more}"


def pick_state(ckpt, use_ema: bool = True) -> tuple[dict, str]:
    """The state_dict to convert and which entry it came from."""
    if not isinstance(ckpt, dict) or not ({"encoder", "model_ema"} & set(ckpt)):
        keys = sorted(ckpt)[:8] if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ConversionError(f"not a MotionCLR training checkpoint: no 'encoder' or 'model_ema' entry (found {keys})")
    entry = "model_ema" if use_ema and "model_ema" in ckpt else "encoder"
    if entry not in ckpt:
        raise ConversionError("the checkpoint has no 'encoder' entry (and --no-ema was given)")
    state = ckpt[entry]
    if not isinstance(state, dict) or not state:
        raise ConversionError(f"checkpoint entry '{entry}' is not a state_dict")
    # AveragedModel's layout: "module."-prefixed keys plus an n_averaged counter.
    if any(k.startswith("module.") for k in state) or "n_averaged" in state:
        state = {k[len("module.") :] if k.startswith("module.") else k: v for k, v in state.items()}
        state.pop("n_averaged", None)
    bad = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise ConversionError(f"checkpoint entry '{entry}' holds non-tensors: {bad[:5]}")
    return state, entry


def config_from_state(state: dict) -> MotionCLRConfig:
    """The MotionCLR architecture the tensor shapes describe (heads and groups: the release's)."""

    def shape(name):
        if name not in state:
            raise ConversionError(f"not a MotionCLR checkpoint: tensor '{name}' is missing")
        return tuple(state[name].shape)

    levels = 0
    while f"unet.downs.{levels}.0.conv1d.blocks.0.block.weight" in state:
        levels += 1
    if levels == 0:
        raise ConversionError("not a MotionCLR checkpoint: no U-Net down levels (unet.downs.0.0...)")
    widths = [shape(f"unet.downs.{i}.0.conv1d.blocks.0.block.weight")[0] for i in range(levels)]
    base = 512 if all(w % 512 == 0 for w in widths) else int(np.gcd.reduce(widths))
    first = shape("unet.downs.0.0.conv1d.blocks.0.block.weight")
    time_mlp = shape("unet.time_mlp.1.weight")
    embed = shape("embed_text.weight")
    text_layers = 0
    while f"textTransEncoder.layers.{text_layers}.linear1.weight" in state:
        text_layers += 1
    clip_pos = shape(CLIP_PREFIX + "positional_embedding")
    return MotionCLRConfig(
        input_feats=shape("unet.final_conv.weight")[0],
        base_dim=base,
        dim_mults=tuple(w // base for w in widths),
        time_dim=time_mlp[1],
        text_latent_dim=embed[0],
        text_dim=embed[1],
        max_tokens=clip_pos[0],
        text_encoder="clip",
        text_ff=shape("textTransEncoder.layers.0.linear1.weight")[0] if text_layers else 2048,
        text_layers=text_layers,
        kernel_size=first[2] if len(first) == 3 else 5,
        pe_len=shape(PE_KEY)[0] if PE_KEY in state else 5000,
    )


def split_and_check(state: dict) -> tuple[MotionCLRConfig, dict, dict]:
    """Checks every tensor against the architecture; returns (config, motion weights, CLIP text weights)."""
    cfg = config_from_state(state)
    try:
        with torch.device("meta"):  # shapes only: nothing is allocated
            cfg_model = MotionCLR(cfg)
    except Exception as exc:  # shapes that cannot form a network
        raise ConversionError(f"the tensor shapes do not describe a MotionCLR network ({exc})") from exc
    expected = {k: tuple(v.shape) for k, v in cfg_model.state_dict().items()}
    del cfg_model
    motion = {k: v for k, v in state.items() if not k.startswith(CLIP_PREFIX)}
    clip = {k[len(CLIP_PREFIX) :]: v for k, v in state.items() if k.startswith(CLIP_PREFIX)}
    problems = []
    missing = set(expected) - set(motion) - {PE_KEY}
    unexpected = set(motion) - set(expected)
    wrong = [
        f"{k} {tuple(motion[k].shape)} (expected {expected[k]})"
        for k in expected
        if k in motion and tuple(motion[k].shape) != expected[k]
    ]
    if missing:
        problems.append(_problems("missing", missing))
    if unexpected:
        problems.append(_problems("unexpected", unexpected))
    if wrong:
        problems.append(_problems("wrong shape", wrong))

    if not clip:
        problems.append("no CLIP weights (clip_model.*): the released checkpoint stores CLIP ViT-B/32 inside it")
        clip_text = {}
    else:
        ccfg = ClipTextTransformer.config_from_state_dict(clip)
        with torch.device("meta"):
            ref = {k: tuple(v.shape) for k, v in ClipTextTransformer(ccfg).state_dict().items()}
        used = {k for k in ref if k not in ("text_projection", "logit_scale")}
        cmissing = {CLIP_PREFIX + k for k in used if k not in clip}
        cwrong = [
            f"{CLIP_PREFIX}{k} {tuple(clip[k].shape)}" for k in used if k in clip and tuple(clip[k].shape) != ref[k]
        ]
        stray = {CLIP_PREFIX + k for k in clip if k not in ref and not k.startswith("visual.")}
        if cmissing:
            problems.append(_problems("missing CLIP text tensors", cmissing))
        if cwrong:
            problems.append(_problems("CLIP text tensors with wrong shapes", cwrong))
        if stray:
            problems.append(_problems("unexpected CLIP tensors", stray))
        if ccfg.width != cfg.text_dim:
            problems.append(f"CLIP width {ccfg.width} does not match embed_text's input {cfg.text_dim}")
        if ccfg.vocab_size != 49408 or ccfg.context_length != 77:
            problems.append(
                f"CLIP text tower has vocabulary {ccfg.vocab_size} and context {ccfg.context_length} (expected 49408, 77)"
            )
        clip_text = {k: clip[k] for k in sorted(used) if k in clip}
    if problems:
        raise ConversionError("not the released MotionCLR architecture: " + "; ".join(problems))
    return cfg, {k: motion[k] for k in expected if k != PE_KEY}, clip_text


def load_meta(meta_dir: pathlib.Path, feats: int) -> tuple[np.ndarray, np.ndarray]:
    out = []
    for name in ("mean", "std"):
        path = meta_dir / f"{name}.npy"
        if not path.is_file():
            raise ConversionError(f"{path} is missing (the release has meta/mean.npy and meta/std.npy)")
        a = np.load(path, allow_pickle=False)
        if a.shape != (feats,) or not np.issubdtype(a.dtype, np.floating):
            raise ConversionError(f"{path}: expected a float array of shape ({feats},), got {a.dtype} {a.shape}")
        if not np.isfinite(a).all():
            raise ConversionError(f"{path} holds non-finite values")
        out.append(a.astype(np.float32))
    if (out[1] <= 0).any():
        raise ConversionError(f"{meta_dir / 'std.npy'} has entries <= 0")
    return out[0], out[1]


def read_merges(vocab: pathlib.Path) -> tuple[str, str]:
    """CLIP's merges text (header line + the 48,894 merges it uses) and the file's sha256."""
    raw = vocab.read_bytes()
    text = gzip.decompress(raw).decode("utf-8") if raw[:2] == b"\x1f\x8b" else raw.decode("utf-8")
    lines = text.split("\n")[: 1 + 49152 - 256 - 2]
    if len(lines) < 1 + 49152 - 256 - 2 or "#version" not in lines[0]:
        raise ConversionError(f"{vocab} is not CLIP's bpe_simple_vocab_16e6.txt(.gz)")
    return "\n".join(lines), hashlib.sha256(raw).hexdigest()


def load_checkpoint(checkpoint: pathlib.Path):
    """torch.load without executing code; memory-mapped unless the file predates torch's zip
    format (then it has to be read into memory)."""
    try:
        try:
            return torch.load(checkpoint, map_location="cpu", weights_only=True, mmap=True)
        except RuntimeError as exc:
            if "mmap" not in str(exc) or "zipfile" not in str(exc):
                raise
            return torch.load(checkpoint, map_location="cpu", weights_only=True)
    except Exception as exc:  # not a torch file, or one holding arbitrary objects
        raise ConversionError(f"{checkpoint} is not a torch checkpoint this converter can read ({exc})") from exc


def convert(
    checkpoint: pathlib.Path,
    meta_dir: pathlib.Path,
    out: pathlib.Path,
    fp16: bool = False,
    vocab: pathlib.Path | None = None,
    use_ema: bool = True,
) -> dict:
    from safetensors.torch import save_file

    checkpoint = pathlib.Path(checkpoint)
    if not checkpoint.is_file():
        raise ConversionError(f"{checkpoint} does not exist")
    ckpt = load_checkpoint(checkpoint)
    state, entry = pick_state(ckpt, use_ema)
    cfg, motion, clip_text = split_and_check(state)
    mean, std = load_meta(pathlib.Path(meta_dir), cfg.input_feats)
    vocab = pathlib.Path(vocab or default_vocab_path())
    merges, vocab_sha = read_merges(vocab)

    dtype = torch.float16 if fp16 else torch.float32
    tensors = {k: v.to(dtype).contiguous() for k, v in motion.items()}
    tensors.update({CLIP_PREFIX + k: v.to(dtype).contiguous() for k, v in clip_text.items()})
    tensors["meta.mean"] = torch.from_numpy(mean)
    tensors["meta.std"] = torch.from_numpy(std)
    ccfg = ClipTextTransformer.config_from_state_dict(clip_text)
    metadata = {
        "format": "motionclr",
        "config": cfg.to_json(),
        "clip_text_config": json.dumps({"width": ccfg.width, "layers": ccfg.layers, "heads": ccfg.heads}),
        "clip_bpe": merges,
        "clip_vocab_source": vocab.name,
        "clip_vocab_sha256": vocab_sha,
        "model_name": "MotionCLR (official release, HumanML3D)",
        "source_checkpoint": checkpoint.name,
        "source_weights": entry,
        "total_it": str(ckpt.get("total_it", "")),
        "weights_dtype": "f16" if fp16 else "f32",
        # The authors' default sampler; the engine's "auto" sampler reads it.
        "default_sampler": "dpmpp-sde",
        "license": LICENSE,
    }
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")  # renamed at the end: no half-written file in place
    save_file(tensors, str(tmp), metadata=metadata)
    tmp.replace(out)
    return {"entry": entry, "config": cfg, "tensors": len(tensors), "bytes": out.stat().st_size}


def reference_models(checkpoint: pathlib.Path, use_ema: bool = True) -> tuple[MotionCLR, ClipTextTransformer, str]:
    """The PyTorch reference of a checkpoint (float32, eval): MotionCLR and its CLIP text tower,
    loaded strictly from the same entry the converter picks."""
    state, entry = pick_state(load_checkpoint(checkpoint), use_ema)
    cfg = config_from_state(state)
    model = MotionCLR(cfg)
    model.load_state_dict({k: v for k, v in state.items() if not k.startswith(CLIP_PREFIX)}, strict=True)
    clip_state = {
        k[len(CLIP_PREFIX) :]: v
        for k, v in state.items()
        if k.startswith(CLIP_PREFIX) and not k.startswith(CLIP_PREFIX + "visual.")
    }
    clip = ClipTextTransformer(ClipTextTransformer.config_from_state_dict(clip_state))
    clip.load_state_dict(clip_state, strict=True)
    return model.eval(), clip.eval(), entry


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, type=pathlib.Path, help="the released latest.tar")
    p.add_argument("--meta", required=True, type=pathlib.Path, help="folder with mean.npy and std.npy")
    p.add_argument("--out", required=True, type=pathlib.Path, help="output .safetensors")
    p.add_argument("--fp16", action="store_true", help="store the weights as float16 (half the size)")
    p.add_argument("--vocab", type=pathlib.Path, default=None, help="CLIP's bpe_simple_vocab_16e6.txt.gz")
    p.add_argument("--no-ema", action="store_true", help="convert 'encoder' even when 'model_ema' exists")
    a = p.parse_args(argv)
    try:
        info = convert(a.checkpoint, a.meta, a.out, a.fp16, a.vocab, not a.no_ema)
    except ConversionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.out} ({info['bytes'] / 1e9:.2f} GB, {info['tensors']} tensors, '{info['entry']}' weights)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
