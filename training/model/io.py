"""The safetensors file the native engine loads: writing a reference MotionCLR to it, reading it back.

Layout of the file:
- every trainable tensor under its official state_dict name (the fixed sinusoidal table
  `unet.time_mlp.0.pe` is dropped: the engine regenerates it);
- `meta.mean` and `meta.std` (float32, [input_feats]): the normalisation of the features;
- `__metadata__`: "format" = "motionclr", "config" = the MotionCLRConfig as JSON, plus free-form
  strings such as "license" and "model_name";
- optionally the vocabulary of the training data (`known_actions.embeddings` and the metadata
  `known_actions`, training/coverage.py): the engine then warns for prompts it does not know.

The command that exports a training checkpoint is training/export.py.
"""

from __future__ import annotations

import pathlib

import numpy as np
import torch

from training.coverage import with_vocabulary, write_model
from training.model.motionclr import MotionCLR, MotionCLRConfig

DTYPES = {"f32": torch.float32, "f16": torch.float16, "bf16": torch.bfloat16}
SKIPPED = ("unet.time_mlp.0.pe",)


def export_model(
    model: MotionCLR,
    out: pathlib.Path,
    mean: np.ndarray | None = None,
    std: np.ndarray | None = None,
    dtype: str = "f32",
    extra_metadata: dict | None = None,
    vocabulary: tuple | None = None,
) -> None:
    """vocabulary: (embeddings float16 [rows, 384], metadata JSON) from training.coverage's
    make_vocabulary, written as the file's known actions."""
    cfg = model.cfg
    if mean is None:
        mean = np.zeros(cfg.input_feats, np.float32)
    if std is None:
        std = np.ones(cfg.input_feats, np.float32)
    tensors = {}
    for name, value in model.state_dict().items():
        if name in SKIPPED:
            continue
        tensors[name] = value.detach().to(DTYPES[dtype]).contiguous().cpu()
    # Normalisation stays float32 whatever the weight dtype: it is tiny and precision matters.
    tensors["meta.mean"] = torch.as_tensor(np.asarray(mean, np.float32)).contiguous()
    tensors["meta.std"] = torch.as_tensor(np.asarray(std, np.float32)).contiguous()
    metadata = {"format": "motionclr", "config": cfg.to_json()}
    for k, v in (extra_metadata or {}).items():
        metadata[k] = str(v)
    if vocabulary is not None:
        tensors, metadata = with_vocabulary(tensors, metadata, *vocabulary)
    write_model(out, tensors, metadata)  # atomic: a crash never leaves half a model


def load_exported(path: pathlib.Path) -> tuple[MotionCLR, np.ndarray, np.ndarray, dict]:
    """Reads an exported file back into a float32 reference model (used by tests and evaluation)."""
    import json

    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        if meta.get("format") != "motionclr":
            raise ValueError(f"{path}: not a MotionCLR safetensors file (format={meta.get('format')!r})")
        cfg = MotionCLRConfig.from_dict(json.loads(meta["config"]))
        state = {k: f.get_tensor(k).float() for k in f.keys()}
    mean = state.pop("meta.mean").numpy()
    std = state.pop("meta.std").numpy()
    for k in [k for k in state if k.startswith("known_actions.")]:  # data of the file, not weights
        del state[k]
    model = MotionCLR(cfg)
    missing, unexpected = model.load_state_dict(state, strict=False)
    missing = [k for k in missing if k not in SKIPPED]
    if missing or unexpected:
        raise ValueError(f"{path}: missing {missing[:5]} unexpected {unexpected[:5]}")
    return model.eval(), mean, std, meta
