"""train.frozen (training/trainer.py's freeze): the named parameters stay exactly as they were
through optimiser steps (no gradient, no weight decay), the others train, and a prefix that names
no parameter is refused instead of silently training everything."""

import pytest
import torch
from conftest import randomize

from training.config import load_config
from training.model.motionclr import MotionCLR, MotionCLRConfig
from training.trainer import freeze

TINY = {"base_dim": 16, "dim_mults": [1, 1], "time_dim": 16, "text_latent_dim": 16, "text_ff": 32, "text_layers": 1,
        "text_dim": 384, "max_tokens": 8}  # fmt: skip
TEXT_HEAD = ("embed_text", "textTransEncoder", "text_ln")


def test_frozen_parameters_do_not_move_and_the_rest_trains():
    torch.manual_seed(0)
    model = randomize(MotionCLR(MotionCLRConfig.from_dict(TINY)))
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    trainable = freeze(model, TEXT_HEAD)
    opt = torch.optim.AdamW(trainable, lr=1e-2, weight_decay=0.1)
    x = torch.randn(2, 16, 263)
    t = torch.tensor([5, 500])
    tokens = torch.randn(2, 8, 384)
    for _ in range(2):
        opt.zero_grad()
        out = model(x, t, tokens, cond_indices=torch.tensor([0, 1]))
        out.square().mean().backward()
        opt.step()
    moved = {n for n, p in model.named_parameters() if not torch.equal(p, before[n])}
    head = {n for n in before if n.split(".")[0] in TEXT_HEAD}
    assert head and not (moved & head)  # the text head is bit for bit the same
    assert len(moved) > 0.9 * len(set(before) - head)  # nearly every other tensor trains
    assert sum(p.numel() for p in trainable) < sum(p.numel() for p in model.parameters())


def test_a_prefix_that_names_nothing_is_refused():
    model = MotionCLR(MotionCLRConfig.from_dict(TINY))
    with pytest.raises(ValueError, match="textTransEncodr"):
        freeze(model, ("textTransEncodr",))


def test_the_frozen_text_config_names_the_text_head():
    c = load_config("training/configs/language-default-teacher-frozen-text.json")
    assert tuple(c.train.frozen) == TEXT_HEAD
    freeze(MotionCLR(MotionCLRConfig.from_dict(TINY)), c.train.frozen)  # every prefix exists
