"""Growing a model's FFNs (training/grow.py): the grown model computes what the file does, training
with train.new_only moves only the new channels (every old entry stays bit for bit), and anything
other than FFN growth is refused by name."""

import dataclasses

import pytest
import torch
from conftest import randomize

from training.grow import NewOnly, adapter_masks, load_grown
from training.model.motionclr import MotionCLR, MotionCLRConfig

TINY = {"base_dim": 16, "dim_mults": [1, 1], "time_dim": 16, "text_latent_dim": 16, "text_ff": 32, "text_layers": 1,
        "text_dim": 384, "max_tokens": 8, "dropout": 0.0}  # fmt: skip


def _inputs():
    g = torch.Generator().manual_seed(1)
    return torch.randn(2, 16, 263, generator=g), torch.tensor([5, 500]), torch.randn(2, 8, 384, generator=g)


def _pair():
    torch.manual_seed(0)
    base = randomize(MotionCLR(MotionCLRConfig.from_dict(TINY))).eval()
    grown = MotionCLR(MotionCLRConfig.from_dict(TINY | {"ffn_mult": 8})).eval()
    return base, grown, load_grown(grown, base.state_dict())


def test_a_grown_model_computes_what_its_file_does():
    base, grown, masks = _pair()
    x, t, tokens = _inputs()
    with torch.no_grad():
        want = base(x, t, tokens, cond_indices=torch.tensor([0, 1]))
        got = grown(x, t, tokens, cond_indices=torch.tensor([0, 1]))
    assert torch.allclose(got, want, atol=1e-6, rtol=0)
    assert masks and all(".ffn.linear" in n for n in masks)
    # half of every grown FFN tensor is new: linear1's rows and bias, linear2's columns
    assert all(abs(m.float().mean().item() - 0.5) < 1e-6 for m in masks.values())


def test_new_only_trains_the_new_channels_and_keeps_every_old_entry():
    base, grown, masks = _pair()
    grown.train()
    before = {n: p.detach().clone() for n, p in grown.named_parameters()}
    keep = NewOnly(grown, masks)
    opt = torch.optim.AdamW(keep.param_groups(), lr=1e-2, weight_decay=0.1)
    ema = MotionCLR(MotionCLRConfig.from_dict(TINY | {"ffn_mult": 8}))
    ema.load_state_dict(grown.state_dict())
    x, t, tokens = _inputs()
    for _ in range(3):
        opt.zero_grad()
        grown(x, t, tokens, cond_indices=torch.tensor([0, 1])).square().mean().backward()
        opt.step()
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), grown.parameters()):
                if pm.requires_grad:
                    pe.mul_(0.9).add_(pm.detach(), alpha=0.1)
        keep.keep_old(ema, grown)
    for name, p in grown.named_parameters():
        old = ~masks[name] if name in masks else torch.ones_like(p, dtype=torch.bool)
        assert torch.equal(p[old], before[name][old]), name
        assert torch.equal(dict(ema.named_parameters())[name][old], before[name][old]), name
    moved = [n for n in masks if not torch.equal(dict(grown.named_parameters())[n], before[n])]
    assert len(moved) >= len(masks) // 2  # linear2's new columns train from the first step, linear1's after
    # and the grown model now answers differently from its file
    with torch.no_grad():
        assert not torch.allclose(grown.eval()(x, t, tokens, cond_indices=torch.tensor([0, 1])),
                                  base(x, t, tokens, cond_indices=torch.tensor([0, 1])))  # fmt: skip


def test_growth_other_than_the_ffn_is_refused():
    torch.manual_seed(0)
    base = MotionCLR(MotionCLRConfig.from_dict(TINY))
    wider_text = MotionCLR(MotionCLRConfig.from_dict(TINY | {"text_ff": 64}))
    with pytest.raises(ValueError, match="textTransEncoder"):
        load_grown(wider_text, base.state_dict())
    narrower = MotionCLR(dataclasses.replace(MotionCLRConfig.from_dict(TINY), ffn_mult=2))
    with pytest.raises(ValueError, match="ffn.linear"):
        load_grown(narrower, base.state_dict())


def test_new_only_refuses_a_model_that_did_not_grow():
    base = MotionCLR(MotionCLRConfig.from_dict(TINY))
    same = MotionCLR(MotionCLRConfig.from_dict(TINY))
    with pytest.raises(ValueError, match="nothing new to train"):
        NewOnly(same, load_grown(same, base.state_dict()))


def test_the_adapter_output_layer_is_new_zero_and_trained_whole():
    torch.manual_seed(0)
    base = randomize(MotionCLR(MotionCLRConfig.from_dict(TINY))).eval()
    grown = MotionCLR(MotionCLRConfig.from_dict(TINY | {"ffn_mult": 8, "adapter_output": True})).eval()
    masks = load_grown(grown, base.state_dict())
    x, t, tokens = _inputs()
    with torch.no_grad():
        want = base(x, t, tokens, cond_indices=torch.tensor([0, 1]))
        got = grown(x, t, tokens, cond_indices=torch.tensor([0, 1]))
    assert torch.allclose(got, want, atol=1e-6, rtol=0)
    for name in ("unet.final_adapter.weight", "unet.final_adapter.bias"):
        assert masks[name].all()
        assert not dict(grown.named_parameters())[name].any()
    # It is registered after every block, so it comes last among the trained tensors (the order a
    # fork from a checkpoint without it relies on, training/trainer.py _load_fork).
    keep = NewOnly(grown, masks)
    names = {id(p): n for n, p in grown.named_parameters()}
    assert [names[id(p)] for p in keep.partial][-2:] == ["unet.final_adapter.weight", "unet.final_adapter.bias"]


def test_a_fork_into_a_model_with_the_output_layer_keeps_the_optimiser_state():
    from training.trainer import _load_fork

    torch.manual_seed(0)
    base = randomize(MotionCLR(MotionCLRConfig.from_dict(TINY))).eval()

    def run(cfg):
        model = MotionCLR(MotionCLRConfig.from_dict(TINY | cfg))
        keep = NewOnly(model, load_grown(model, base.state_dict()))
        return model, keep, torch.optim.AdamW(keep.param_groups(), lr=1e-3)

    old, _, old_opt = run({"ffn_mult": 8})
    x, t, tokens = _inputs()
    for _ in range(2):
        old_opt.zero_grad()
        old(x, t, tokens, cond_indices=torch.tensor([0, 1])).square().mean().backward()
        old_opt.step()
    ck = {"model": old.state_dict(), "ema": old.state_dict(), "opt": old_opt.state_dict()}
    new, _, new_opt = run({"ffn_mult": 8, "adapter_output": True})
    ema = MotionCLR(new.cfg)
    ema.load_state_dict(new.state_dict())
    added = _load_fork(new, ema, new_opt, ck)
    assert added == ["unet.final_adapter.bias", "unet.final_adapter.weight"]
    for name, p in old.state_dict().items():
        assert torch.equal(new.state_dict()[name], p)
    params = new_opt.param_groups[0]["params"]
    assert all(int(new_opt.state[p]["step"]) == 2 for p in params[:-2])
    assert all(p not in new_opt.state for p in params[-2:])
    # the other way round (a checkpoint with tensors this model lacks) is another network
    with pytest.raises(ValueError, match="another network"):
        small, _, small_opt = run({"ffn_mult": 8})
        _load_fork(small, MotionCLR(small.cfg), small_opt, {"model": new.state_dict(), "ema": new.state_dict(),
                                                             "opt": new_opt.state_dict()})  # fmt: skip


def test_a_model_with_an_adapter_trains_only_the_adapter_and_its_base_rows_stay_bit_for_bit():
    """training.finetune of the bundled model: same width, so nothing grew; new_only trains the
    adapter's channels and output layer, and a row with the adapter off computes what it did."""
    torch.manual_seed(0)
    cfg = TINY | {"ffn_mult": 8, "adapter_from": 4, "adapter_actions": ["kick"], "adapter_output": True}
    model = randomize(MotionCLR(MotionCLRConfig.from_dict(cfg))).eval()
    masks = adapter_masks(model)
    ffn = [n for n in masks if ".ffn." in n]
    assert sorted(set(masks) - set(ffn)) == ["unet.final_adapter.bias", "unet.final_adapter.weight"]
    assert all(masks[n].all() for n in masks if n not in ffn)
    assert ffn and all(abs(masks[n].float().mean().item() - 0.5) < 1e-6 for n in ffn)  # channels 4C.. of 8C
    assert adapter_masks(MotionCLR(MotionCLRConfig.from_dict(TINY))) == {}
    x, t, tokens = _inputs()
    off, on = torch.zeros(2), torch.ones(2)

    def answer(gate):
        with torch.no_grad(), model.adapter_gated(gate):
            return model(x, t, tokens, cond_indices=torch.tensor([0, 1]))

    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    keep = NewOnly(model, masks)
    # (after NewOnly: with no text-encoder weight needing a gradient, PyTorch's transformer layers
    # take their fused inference path, whose rounding differs)
    base_before, adapter_before = answer(off), answer(on)
    opt = torch.optim.AdamW(keep.param_groups(), lr=1e-2, weight_decay=0.1)
    model.train()
    for _ in range(3):
        opt.zero_grad()
        model(x, t, tokens, cond_indices=torch.tensor([0, 1])).square().mean().backward()  # trained all on
        opt.step()
    model.eval()
    for name, p in model.named_parameters():
        old = ~masks[name] if name in masks else torch.ones_like(p, dtype=torch.bool)
        assert torch.equal(p[old], before[name][old]), name
    assert torch.equal(answer(off), base_before)  # the base's rows, bit for bit
    assert not torch.allclose(answer(on), adapter_before)  # the adapter learnt
