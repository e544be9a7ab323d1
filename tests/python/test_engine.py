"""The native engine end to end against the PyTorch reference, plus its request validation."""

import numpy as np
import pytest
import torch

from training.model.diffusion import make_scheduler
from training.model.text_encoders import MiniLMEncoder

PROMPT = "a person walks forward, then waves the right hand."


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


def reference_run(model, prompt, frames, steps, sampler, x_init, step_noise, guidance=2.5):
    """The reference loop in float64: MiniLM features -> text head -> diffusers scheduler."""
    enc = MiniLMEncoder(max_tokens=model.cfg.max_tokens)
    m = model.double()
    with torch.no_grad():
        feats, _ = enc.encode([prompt])
        cond = m.encode_text(feats.double())
        sched = make_scheduler(sampler, steps)
        x = torch.from_numpy(x_init.astype(np.float64)).reshape(1, frames, 263)
        for i, t in enumerate(sched.timesteps):
            tt = torch.full((1,), int(t), dtype=torch.long)
            x0 = m.forward_with_cfg(x, tt, cond, guidance)
            kw = {}
            if sampler == "dpmpp-sde":
                kw["variance_noise"] = torch.from_numpy(step_noise[i].astype(np.float64)).reshape(1, frames, 263)
            x = sched.step(x0, t, x, **kw).prev_sample
    model.float()
    return x.numpy()[0]


@pytest.mark.parametrize("sampler", ["ddim", "dpmpp", "dpmpp-sde"])
def test_whole_run_matches_reference(motionclr_module, small_model_file, sampler):
    path, model, _, _ = small_model_file
    frames, steps = 40, 10
    rng = np.random.default_rng(1)
    x_init = rng.standard_normal(frames * 263).astype(np.float32)
    noise = rng.standard_normal((steps, frames * 263)).astype(np.float32)
    engine = motionclr_module.Engine(str(path))
    out = engine.generate(
        PROMPT,
        frames=frames,
        steps=steps,
        sampler=sampler,
        threads=2,
        initial_noise=x_init,
        step_noise=noise if sampler == "dpmpp-sde" else None,
    )
    ref = reference_run(model, PROMPT, frames, steps, sampler, x_init, noise)
    err = nmse(out["normalized"][0], ref)
    print(f"{sampler}: normalised error {err:.3e}")
    assert err <= 1e-8


def test_a_grown_ffn_matches_reference(motionclr_module, small_model_file, tmp_path):
    """A model grown with wider FFNs (training/grow.py, config ffn_mult) runs natively as in PyTorch."""
    import dataclasses

    from training.model.io import export_model
    from training.model.motionclr import MotionCLR

    path, model, mean, std = small_model_file
    grown = MotionCLR(dataclasses.replace(model.cfg, ffn_mult=6)).eval()
    torch.manual_seed(4)
    with torch.no_grad():  # every parameter random, the new FFN channels included
        for p in grown.parameters():
            p.copy_(torch.randn_like(p) * 0.05)
    out_path = tmp_path / "grown.safetensors"
    export_model(grown, out_path, mean, std, "f32", {"model_name": "grown-test"})
    (tmp_path / "minilm-l6-v2.safetensors").symlink_to(path.parent / "minilm-l6-v2.safetensors")
    frames, steps = 24, 4
    x_init = np.random.default_rng(2).standard_normal(frames * 263).astype(np.float32)
    out = motionclr_module.Engine(str(out_path)).generate(
        PROMPT, frames=frames, steps=steps, sampler="ddim", threads=2, initial_noise=x_init
    )
    err = nmse(out["normalized"][0], reference_run(grown, PROMPT, frames, steps, "ddim", x_init, None))
    print(f"ffn_mult 6: normalised error {err:.3e}")
    assert err <= 1e-8


def test_same_seed_same_bits(motionclr_module, small_model_file):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    a = engine.generate([PROMPT, "someone jogs"], frames=48, seed=7, threads=2, sampler="dpmpp-sde")
    b = engine.generate([PROMPT, "someone jogs"], frames=48, seed=7, threads=2, sampler="dpmpp-sde")
    c = engine.generate([PROMPT, "someone jogs"], frames=48, seed=8, threads=2, sampler="dpmpp-sde")
    assert np.array_equal(a["joints"], b["joints"])
    assert not np.array_equal(a["joints"], c["joints"])


def test_denormalisation_and_joints(motionclr_module, small_model_file):
    path, _, mean, std = small_model_file
    engine = motionclr_module.Engine(str(path))
    out = engine.generate(PROMPT, frames=32, seed=3, smooth=False)
    np.testing.assert_allclose(out["features"][0], out["normalized"][0] * std + mean, rtol=1e-5, atol=1e-5)
    joints = motionclr_module.features_to_joints(out["features"][0])
    joints[..., 1] -= joints[..., 1].min()  # the engine puts the figure on the floor
    np.testing.assert_allclose(out["joints"][0], joints, atol=1e-5)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(prompts=""), "prompt is empty"),
        (dict(prompts="   "), "prompt is empty"),
        (dict(prompts=[]), "no prompt"),
        (dict(prompts="walk " * 40), "too long"),
        (dict(prompts=PROMPT, frames=5), "frames must be in [20, 196]"),
        (dict(prompts=PROMPT, frames=197), "frames must be in [20, 196]"),
        (dict(prompts=PROMPT, sampler="euler"), "unknown sampler 'euler'"),
        (dict(prompts=PROMPT, steps=0), "steps must be in"),
        (dict(prompts=PROMPT, initial_noise=np.zeros(3, np.float32)), "initial_noise has 3 values"),
    ],
)
def test_bad_requests_raise_clear_errors(motionclr_module, small_model_file, kwargs, message):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    with pytest.raises(motionclr_module.Error, match=None) as info:
        engine.generate(**kwargs)
    assert message in str(info.value)


def test_unknown_word(motionclr_module, small_model_file):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    with pytest.raises(motionclr_module.Error, match="unknown word"):
        engine.tokenize("a person waves \u2603\ufe0f\U0001f9d9")


def test_cancel_and_progress(motionclr_module, small_model_file):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    seen = []
    engine.generate(PROMPT, frames=24, steps=4, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    with pytest.raises(motionclr_module.Cancelled):
        engine.generate(PROMPT, frames=24, steps=4, progress=lambda d, t: d < 2)
    token = motionclr_module.CancelToken()
    token.cancel()
    with pytest.raises(motionclr_module.Cancelled):
        engine.generate(PROMPT, frames=24, steps=4, cancel=token)


def test_bad_weight_files(motionclr_module, tmp_path, small_model_file):
    data = small_model_file[0].read_bytes()
    (tmp_path / "minilm-l6-v2.safetensors").symlink_to(small_model_file[0].parent / "minilm-l6-v2.safetensors")
    cases = {
        "truncated.safetensors": (data[: len(data) // 2], "truncated"),
        "empty.safetensors": (b"", "shorter than 8 bytes"),
        "garbage.safetensors": (b"\x10\x00\x00\x00\x00\x00\x00\x00not json at all!", "JSON"),
    }
    for name, (blob, message) in cases.items():
        p = tmp_path / name
        p.write_bytes(blob)
        with pytest.raises(motionclr_module.Error) as info:
            motionclr_module.Engine(str(p))
        assert message.lower() in str(info.value).lower(), (name, str(info.value))
    with pytest.raises(motionclr_module.Error, match="No such file|cannot open|not found|does not exist"):
        motionclr_module.Engine(str(tmp_path / "missing.safetensors"))


def test_auto_sampler_is_dpmpp_without_a_model_default(motionclr_module, small_model_file):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    kw = dict(frames=24, seed=3, steps=3, threads=2)
    auto = engine.generate("a person walks", **kw)["normalized"]
    assert np.array_equal(auto, engine.generate("a person walks", sampler="dpmpp", **kw)["normalized"])


def test_guidance_defaults_to_the_model_s_default_guidance(motionclr_module, small_model_file, tmp_path):
    from training.model.io import export_model

    _, model, mean, std = small_model_file
    kw = dict(frames=24, seed=3, steps=3, threads=2)
    plain = motionclr_module.Engine(str(small_model_file[0]))
    assert plain.default_guidance == 2.5  # no metadata: the released app's
    assert np.array_equal(plain.generate("a person walks", **kw)["normalized"],
                          plain.generate("a person walks", guidance=2.5, **kw)["normalized"])  # fmt: skip
    (tmp_path / "minilm-l6-v2.safetensors").symlink_to(small_model_file[0].parent / "minilm-l6-v2.safetensors")
    path = tmp_path / "g.safetensors"
    export_model(model, path, mean, std, "f32", {"default_guidance": 1.5})
    engine = motionclr_module.Engine(str(path))
    assert engine.default_guidance == 1.5
    auto = engine.generate("a person walks", **kw)["normalized"]
    assert np.array_equal(auto, engine.generate("a person walks", guidance=1.5, **kw)["normalized"])
    assert not np.array_equal(auto, engine.generate("a person walks", guidance=2.5, **kw)["normalized"])
    export_model(model, path, mean, std, "f32", {"default_guidance": "strong"})
    with pytest.raises(motionclr_module.Error, match="default_guidance 'strong' is not a number"):
        motionclr_module.Engine(str(path))
