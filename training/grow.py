"""Growing a trained model with new FFN channels, and training only what is new.

Why: every fine-tune that taught the bundled model its rare actions (kicks, punches, slashes,
dances) weakened its attention edits on the actions it already had (models/README.md), because
the new actions had to take capacity from the weights the edits rely on. A grown model keeps all
of those weights as they were and learns the new actions in extra hidden channels of each CLR
block's FFN (and, with `model.adapter_output`, in an output layer of their own):

- the config's `model.ffn_mult` is larger than the init file's; `load_grown` copies the file's
  FFN matrices into the leading rows (linear1) and columns (linear2) of the wider ones, and the
  new linear2 columns start at zero (as every FFN's linear2 does, training/model/motionclr.py),
  so the grown model computes exactly what the file does;
- with `train.new_only`, `NewOnly` keeps every value that came from the file fixed: parameters
  with nothing new get no gradient, and the partly new FFN tensors get a gradient mask and no
  weight decay (decoupled decay would shrink their old entries too). Adam's update of an entry
  whose gradient is always zero is exactly zero, so the old entries stay bit-for-bit the file's.

A model that already has an action adapter (`model.adapter_from`) is taught new actions the same
way without growing again: with `train.new_only` its adapter's entries (the FFN hidden channels
from adapter_from * channels on, and the adapter's output layer) are the trainable ones
(`adapter_masks`), so the rows the adapter is off for keep computing the base model bit for bit
(training.finetune of the bundled model).
"""

from __future__ import annotations

import re

import torch

# Tensors a grown model may have that its file lacks: the action adapter's output layer
# (model.adapter_output), zero at first so the grown model still computes what the file does.
NEW_TENSORS = ("unet.final_adapter.",)

# The CLR blocks' FFN tensors and the dimension along which a wider FFN has more entries.
_FFN = re.compile(r"\.ffn\.linear(1|2)\.(weight|bias)$")


def _grown_dim(name: str) -> int | None:
    m = _FFN.search(name)
    if not m:
        return None
    layer, kind = m.groups()
    if layer == "1":
        return 0  # linear1: [mult*C, C] weight, [mult*C] bias: new rows
    return 1 if kind == "weight" else None  # linear2: [C, mult*C] weight: new columns; its bias is [C]


def load_grown(model: torch.nn.Module, state: dict) -> dict:
    """Loads `state` (a trained model's) into `model`, whose FFNs may be wider.

    Returns {parameter name: bool mask of its new entries} for the tensors that grew. Any other
    difference between the two (a missing or extra tensor, another shape) is an error naming it:
    growth adds FFN channels and nothing else."""
    own = model.state_dict()
    new = sorted(n for n in set(own) - set(state) if n.startswith(NEW_TENSORS))
    missing = sorted(set(own) - set(state) - set(new))
    extra = sorted(set(state) - set(own))
    if missing or extra:
        raise ValueError(f"cannot grow: tensors missing from the file {missing[:3]}, not in the model {extra[:3]}")
    masks = {}
    with torch.no_grad():
        for name in new:  # wholly new (the adapter's output layer): keeps its zero start, all trained
            own[name].zero_()
            masks[name] = torch.ones(own[name].shape, dtype=torch.bool)
        for name, target in own.items():
            if name in new:
                continue
            source = state[name]
            if source.shape == target.shape:
                target.copy_(source)
                continue
            dim = _grown_dim(name)
            wider = (
                dim is not None
                and source.dim() == target.dim()
                and all(s == t or d == dim for d, (s, t) in enumerate(zip(source.shape, target.shape)))
                and source.shape[dim] < target.shape[dim]
            )
            if not wider:
                raise ValueError(
                    f"cannot grow {name}: {tuple(source.shape)} -> {tuple(target.shape)} "
                    "(only the CLR blocks' FFN hidden width may grow, model.ffn_mult)"
                )
            old = source.shape[dim]
            target.narrow(dim, 0, old).copy_(source)
            if name.endswith("linear2.weight"):
                target.narrow(dim, old, target.shape[dim] - old).zero_()  # new channels add nothing yet
            mask = torch.zeros(target.shape, dtype=torch.bool)
            mask.narrow(dim, old, target.shape[dim] - old).fill_(True)
            masks[name] = mask
    return masks


def adapter_masks(model: torch.nn.Module) -> dict:
    """{parameter name: bool mask of its adapter entries} of a model with an action adapter
    (training/model/motionclr.py FFN.adapter_begin, final_adapter); {} without one."""
    masks = {}
    for name, p in model.named_parameters():
        if name.startswith(NEW_TENSORS):
            masks[name] = torch.ones(p.shape, dtype=torch.bool)
            continue
        m = _FFN.search(name)
        dim = _grown_dim(name)
        if not m or dim is None:
            continue
        begin = model.get_submodule(name[: m.start()] + ".ffn").adapter_begin
        if begin:
            mask = torch.zeros(p.shape, dtype=torch.bool)
            mask.narrow(dim, begin, p.shape[dim] - begin).fill_(True)
            masks[name] = mask
    return masks


def union(a: dict, b: dict) -> dict:
    """Masks of the entries either set trains."""
    return {n: a[n] | b[n] if n in a and n in b else a.get(n, b.get(n)) for n in set(a) | set(b)}


class NewOnly:
    """Trains only the entries `load_grown` added; everything the file had stays as it was."""

    def __init__(self, model: torch.nn.Module, masks: dict):
        if not masks:
            raise ValueError(
                "train.new_only: nothing new to train (model.ffn_mult is the init file's and it has no adapter)"
            )
        self.masks = {}
        self.partial = []
        for name, p in model.named_parameters():
            mask = masks.get(name)
            p.requires_grad_(mask is not None)
            if mask is None:
                continue
            mask = mask.to(p.device)
            self.masks[name] = mask
            self.partial.append(p)
            p.register_hook(lambda g, m=mask: g * m)

    def param_groups(self) -> list:
        """The optimiser's groups: the grown tensors, every one partly old, so without decay
        (decoupled decay would shrink the old part)."""
        return [{"params": self.partial, "weight_decay": 0.0}]

    def keep_old(self, ema: torch.nn.Module, model: torch.nn.Module) -> None:
        """The averaged copy's old entries are the model's (x*d + x*(1-d) is not always x in float)."""
        with torch.no_grad():
            mp = dict(model.named_parameters())
            for name, pe in ema.named_parameters():
                mask = self.masks.get(name)
                if mask is not None:
                    pe[~mask] = mp[name][~mask]
