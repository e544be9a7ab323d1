"""The action adapter (docs/training.md, "An action adapter"): a grown model's new FFN channels (and
its own output layer, model.adapter_output) run only for prompts whose nearest known action is one
of the adapter's, so every other prompt gets exactly the model it was grown from. Checked in
PyTorch, natively, and between the two."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from test_coverage import TINY_INDEX  # noqa: E402 - the tiny dataset index, shared

from training import coverage as tool
from training import coverage_score as ref
from training.grow import load_grown
from training.model.io import export_model
from training.model.motionclr import MotionCLR, MotionCLRConfig

ADAPTER_ACTIONS = ("kick", "run+stand")
KICK, WALK = "A person kicks hard with the left foot.", "A man walks forward."


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


def grown_from(base: MotionCLR, output: bool = True) -> MotionCLR:
    """The base grown to ffn_mult 8 with random new channels (as after a fine-tune, not zero), and
    with `output` an adapter output layer, random too."""
    grown = MotionCLR(dataclasses.replace(base.cfg, ffn_mult=8, adapter_output=output)).eval()
    load_grown(grown, base.state_dict())
    g = torch.Generator().manual_seed(5)
    with torch.no_grad():
        if output:
            grown.unet.final_adapter.weight.copy_(
                torch.randn(grown.unet.final_adapter.weight.shape, generator=g) * 0.05
            )
            grown.unet.final_adapter.bias.copy_(torch.randn(grown.unet.final_adapter.bias.shape, generator=g) * 0.05)
        for block in grown.unet.blocks_in_order():
            c = block.ffn.linear2.out_features
            block.ffn.linear1.weight[4 * c :] = torch.randn(4 * c, c, generator=g) * 0.05
            block.ffn.linear1.bias[4 * c :] = torch.randn(4 * c, generator=g) * 0.05
            block.ffn.linear2.weight[:, 4 * c :] = torch.randn(c, 4 * c, generator=g) * 0.05
    return grown


@pytest.fixture(scope="module")
def files(small_model_file):
    """(base with vocabulary, grown without adapter, grown with adapter), all float32."""
    from training.model.text_encoders import MiniLMEncoder

    path, base, mean, std = small_model_file
    grown = grown_from(base)
    folder = path.parent
    embeddings, actions = tool.build_vocabulary(TINY_INDEX, MiniLMEncoder(), per_action=2, log=lambda *_: None)
    vocab_json = tool.vocabulary_metadata(actions, 0.6, "tiny", 2)
    out = {}
    for name, model, adapter in [("base", base, False), ("grown", grown, False), ("adapter", grown, True)]:
        if adapter:
            model = MotionCLR(dataclasses.replace(grown.cfg, adapter_from=4, adapter_actions=ADAPTER_ACTIONS))
            model.load_state_dict(grown.state_dict())
        target = folder / f"adapter-test-{name}.safetensors"
        export_model(model.eval(), target, mean, std, "f32", {"model_name": name}, (embeddings, vocab_json))
        out[name] = target
    return out, base, grown


@pytest.mark.parametrize("output", [False, True], ids=["ffn", "ffn+output"])
def test_gate_zero_is_the_base_model_and_one_the_grown_model(small_model_file, output):
    base = small_model_file[1]
    grown = grown_from(base, output)
    adapted = MotionCLR(dataclasses.replace(grown.cfg, adapter_from=4, adapter_actions=ADAPTER_ACTIONS)).eval()
    adapted.load_state_dict(grown.state_dict())
    torch.manual_seed(0)
    x = torch.randn(2, 24, 263, dtype=torch.float64)
    cond = torch.randn(2, 6, base.cfg.text_latent_dim, dtype=torch.float64)
    t = torch.tensor([500, 500])
    with torch.no_grad():
        out = adapted.double().forward_with_cfg(x, t, cond, 2.0, gate=torch.tensor([0.0, 1.0]))
        want_base = base.double().forward_with_cfg(x[:1], t[:1], cond[:1], 2.0)
        want_grown = grown.double().forward_with_cfg(x[1:], t[1:], cond[1:], 2.0)
        ungated = adapted.forward_with_cfg(x, t, cond, 2.0)  # no gate: every channel on, as trained
    base.float()
    assert nmse(out[0], want_base[0]) < 1e-24
    assert nmse(out[1], want_grown[0]) < 1e-24
    assert nmse(ungated[0], want_base[0]) > 1e-4  # the new channels do change the base's answer
    if output:  # and the output layer is part of what the gate switches
        with torch.no_grad():
            grown.unet.final_adapter.weight.zero_()
            grown.unet.final_adapter.bias.zero_()
            no_output = grown.forward_with_cfg(x[1:], t[1:], cond[1:], 2.0)
        assert nmse(no_output[0], want_grown[0]) > 1e-4


def test_native_rows_follow_their_prompts(motionclr_module, files):
    paths, _, _ = files
    frames = 24
    noise = np.random.default_rng(3).standard_normal(2 * frames * 263).astype(np.float32)

    def run(name):
        engine = motionclr_module.Engine(str(paths[name]))
        return engine.generate([KICK, WALK], frames=frames, steps=4, threads=2, initial_noise=noise)

    adapter, grown, base = run("adapter"), run("grown"), run("base")
    assert adapter["adapter"] == [True, False] and base["adapter"] == [False, False]
    assert [c["clause_actions"] for c in adapter["coverage"]] == [["kick"], ["walk"]]
    # The kick row is the grown model's; the walk row is exactly the base model's.
    print("kick vs grown", nmse(adapter["normalized"][0], grown["normalized"][0]),
          "walk vs base", nmse(adapter["normalized"][1], base["normalized"][1]))  # fmt: skip
    assert nmse(adapter["normalized"][0], grown["normalized"][0]) <= 1e-10
    assert nmse(adapter["normalized"][1], base["normalized"][1]) <= 1e-10
    assert nmse(grown["normalized"][1], base["normalized"][1]) > 1e-4
    info = motionclr_module.Engine(str(paths["adapter"])).info
    assert tuple(info["adapter_actions"]) == ADAPTER_ACTIONS
    assert json.loads(info["config"])["adapter_from"] == 4
    assert json.loads(info["config"])["adapter_output"] is True


def test_native_routing_matches_the_reference(motionclr_module, files):
    from training.model.text_encoders import MiniLMEncoder

    paths, _, _ = files
    engine = motionclr_module.Engine(str(paths["adapter"]))
    vocab = tool.read_vocabulary(paths["adapter"])
    encoder = MiniLMEncoder()
    prompts = [KICK, WALK, "someone walks and then kicks", "A man jogs forward and stops.", "waving the right arm",
               "a person strolls ahead; then a kick", "the man runs"]  # fmt: skip
    for p in prompts:
        want = vocab.score(p, lambda texts: ref.sentence_embeddings(encoder, texts))
        got = engine.generate(p, frames=20, steps=1, threads=2)
        assert got["coverage"][0]["clause_actions"] == want["clause_actions"], p
        assert got["adapter"] == [ref.adapter_on(want, ADAPTER_ACTIONS)], p


def test_adapter_files_that_cannot_route_are_refused(motionclr_module, files, tmp_path):
    paths, _, _ = files
    tensors, meta = tool.read_model(paths["adapter"])
    no_vocab = {k: v for k, v in tensors.items() if k != tool.TENSOR}
    meta_no_vocab = {k: v for k, v in meta.items() if k != tool.METADATA}
    bad = tmp_path / "no-vocab.safetensors"
    tool.write_model(bad, no_vocab, meta_no_vocab)
    (tmp_path / "minilm-l6-v2.safetensors").symlink_to(paths["adapter"].parent / "minilm-l6-v2.safetensors")
    with pytest.raises(Exception, match="no vocabulary"):
        motionclr_module.Engine(str(bad))
    cfg = json.loads(meta["config"])
    cfg["adapter_actions"] = ["kick", "cartwheel"]
    unknown = tmp_path / "unknown-action.safetensors"
    tool.write_model(unknown, tensors, dict(meta, config=json.dumps(cfg)))
    with pytest.raises(Exception, match="'cartwheel' is not an action of its vocabulary"):
        motionclr_module.Engine(str(unknown))
    # adapter_output without the layer's tensors
    no_layer = tmp_path / "no-output-layer.safetensors"
    tool.write_model(no_layer, {k: v for k, v in tensors.items() if not k.startswith("unet.final_adapter.")}, meta)
    with pytest.raises(Exception, match="missing tensor 'unet.final_adapter.weight'"):
        motionclr_module.Engine(str(no_layer))


def test_action_guidance_runs_each_row_at_its_own(motionclr_module, files, tmp_path):
    """metadata action_guidance (training.finetune --new-guidance): a prompt of a listed action runs
    at that guidance, every other at the default, as if each ran alone; a request's own guidance
    wins; the request as run keeps "the model's" so that replaying it gives the same take; bad
    metadata is refused by name."""
    paths, _, _ = files
    tensors, meta = tool.read_model(paths["adapter"])
    guided = tmp_path / "guided.safetensors"
    tool.write_model(guided, tensors, dict(meta, action_guidance=json.dumps({"kick": 4.0})))
    (tmp_path / "minilm-l6-v2.safetensors").symlink_to(paths["adapter"].parent / "minilm-l6-v2.safetensors")
    frames = 40
    noise = np.random.default_rng(4).standard_normal(2 * frames * 263).astype(np.float32)
    plain, engine = motionclr_module.Engine(str(paths["adapter"])), motionclr_module.Engine(str(guided))
    default = plain.default_guidance

    def take(e, **kw):
        return e.generate([KICK, WALK], frames=frames, steps=4, threads=2, initial_noise=noise, **kw)

    got = take(engine)
    assert got["guidance"] == [4.0, default] and got["request"]["guidance"] is None
    at4, at_default = take(plain, guidance=4.0), take(plain)
    assert at_default["guidance"] == [default, default]
    assert nmse(got["normalized"][0], at4["normalized"][0]) <= 1e-10  # the kick at 4
    assert nmse(got["normalized"][1], at_default["normalized"][1]) <= 1e-10  # the walk as before
    assert nmse(at4["normalized"][0], at_default["normalized"][0]) > 1e-4  # and 4 is not the default
    again = engine.run(got["request"], initial_noise=noise)
    assert np.array_equal(again["normalized"], got["normalized"])
    assert take(engine, guidance=2.0)["guidance"] == [2.0, 2.0]  # the request's own, for every row
    for value, message in [("[1]", "not a JSON object"), ('{"cartwheel": 3}', "names 'cartwheel', which is not"),
                           ('{"kick": 30}', "gives 'kick' 30, not a number in \\[0, 20\\]")]:  # fmt: skip
        bad = tmp_path / "bad.safetensors"
        tool.write_model(bad, tensors, dict(meta, action_guidance=value))
        with pytest.raises(Exception, match=message):
            motionclr_module.Engine(str(bad))


def test_config_checks_and_the_standard_text():
    plain = MotionCLRConfig(ffn_mult=8)
    assert "adapter" not in plain.to_json()  # files without an adapter keep their config text
    assert json.loads(MotionCLRConfig(adapter_output=True).to_json())["adapter_output"] is True
    cfg = MotionCLRConfig(ffn_mult=8, adapter_from=4, adapter_actions=("kick",))
    again = MotionCLRConfig.from_dict(json.loads(cfg.to_json()))
    assert again.adapter_from == 4 and again.adapter_actions == ("kick",)
    with pytest.raises(ValueError, match="adapter_from must be in 1..ffn_mult-1"):
        MotionCLRConfig.from_dict({"ffn_mult": 4, "adapter_from": 4, "adapter_actions": ["kick"]})
    with pytest.raises(ValueError, match="adapter_actions must list"):
        MotionCLRConfig.from_dict({"ffn_mult": 8, "adapter_from": 4})
