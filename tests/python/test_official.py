"""The released-checkpoint path end to end: a random checkpoint in the official layout
(training/make_official_checkpoint.py) -> training/convert_official.py -> the native engine,
compared with the PyTorch reference (training/model/clip_text.py + training/model/motionclr.py)
computed in float64. Needs OpenAI's CLIP vocabulary from ../shared/data/clip (skips otherwise).

Sizes: the release architecture (506.8 M + CLIP) for the CLIP features, the text head, one guided
forward (64 frames) and a 10-step run (64 frames); a small U-Net with the full CLIP for the
fp16 and converter checks.
"""

from __future__ import annotations

import gc
import json
import pathlib

import numpy as np
import pytest
import torch

from training import convert_official as co
from training import make_official_checkpoint as mk
from training.model.clip_text import SHARED_VOCAB, tokenize
from training.model.diffusion import make_scheduler

TSV = pathlib.Path(__file__).resolve().parents[3] / "shared" / "docs" / "motionclr-state-dict-keys.tsv"
PROMPTS = ["a person walks forward, then waves the right hand.", "someone jumps twice!"]

pytestmark = pytest.mark.skipif(
    not SHARED_VOCAB.is_file(), reason=f"CLIP vocabulary {SHARED_VOCAB} is absent (../shared/data/clip)"
)


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


def rounded_to_fp16(module):
    """float64 copy whose parameters are rounded to float16 (buffers such as the fixed
    sinusoidal table stay exact, as the engine regenerates them)."""
    module = module.double()
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(p.half().double())
    return module


def reference_cond(model, clip, prompts):
    with torch.no_grad():
        feats = clip(tokenize(prompts))
        return feats, model.encode_text(feats)


def reference_run(model, cond, frames, steps, x_init, step_noise, sampler="dpmpp-sde", scale=2.5):
    """The reference sampling loop with injected noise (the dtype follows the model)."""
    dtype = next(model.parameters()).dtype
    rows = cond.shape[0]
    sched = make_scheduler(sampler, steps)
    x = torch.from_numpy(x_init).to(dtype).reshape(rows, frames, 263)
    with torch.no_grad():
        for i, t in enumerate(sched.timesteps):
            tt = torch.full((rows,), int(t), dtype=torch.long)
            x0 = model.forward_with_cfg(x, tt, cond, scale)
            kw = {}
            if sampler == "dpmpp-sde":
                kw["variance_noise"] = torch.from_numpy(step_noise[i]).to(dtype).reshape(rows, frames, 263)
            x = sched.step(x0, t, x, **kw).prev_sample
    return x.numpy()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Small U-Net, full CLIP, with a model_ema entry; converted to f32 and f16."""
    d = tmp_path_factory.mktemp("official-small")
    ckpt = mk.write(d / "release", size="small", seed=3, ema=True)
    f32, f16 = d / "small-f32.safetensors", d / "small-f16.safetensors"
    co.convert(ckpt, d / "release" / "meta", f32)
    co.convert(ckpt, d / "release" / "meta", f16, fp16=True)
    return {"dir": d, "ckpt": ckpt, "meta": d / "release" / "meta", "f32": f32, "f16": f16}


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    """The release architecture, converted in float32 (about 2.3 GB on disk)."""
    d = tmp_path_factory.mktemp("official-release")
    ckpt = mk.write(d / "release", size="release", seed=5)
    gc.collect()
    out = d / "release-f32.safetensors"
    co.convert(ckpt, d / "release" / "meta", out)
    yield {"dir": d, "ckpt": ckpt, "meta": d / "release" / "meta", "f32": out}
    # 5 GB between them: not left behind in pytest's kept temporary folders.
    ckpt.unlink(missing_ok=True)
    out.unlink(missing_ok=True)


def test_checkpoint_has_the_official_layout(release):
    if not TSV.is_file():
        pytest.skip(f"{TSV} is absent")
    want = {}
    for line in TSV.read_text().splitlines()[1:]:
        name, shape = line.split("\t")
        want[name] = tuple(int(x) for x in shape.strip("[]").split(",") if x.strip())
    ckpt = torch.load(release["ckpt"], map_location="cpu", weights_only=True, mmap=True)
    assert set(ckpt) == {"encoder", "opt_encoder", "total_it"}
    got = {k: tuple(v.shape) for k, v in ckpt["encoder"].items()}
    assert len(got) == 963
    assert got == want


def test_converter_output(small):
    from safetensors import safe_open

    model, clip, entry = co.reference_models(small["ckpt"])
    assert entry == "model_ema"
    with safe_open(str(small["f32"]), framework="pt") as f:
        meta = f.metadata()
        keys = set(f.keys())
        assert meta["format"] == "motionclr" and meta["source_weights"] == "model_ema"
        cfg = json.loads(meta["config"])
        assert cfg["text_encoder"] == "clip" and cfg["text_dim"] == 512 and cfg["max_tokens"] == 77
        assert meta["clip_vocab_source"] == "bpe_simple_vocab_16e6.txt.gz"
        assert len(meta["clip_bpe"].split("\n")) == 1 + 48894
        assert "non-commercial" in meta["license"]
        assert not any(k.startswith("clip_model.visual.") for k in keys)
        assert not {"clip_model.text_projection", "clip_model.logit_scale", "unet.time_mlp.0.pe"} & keys
        # The EMA weights, not the raw ones, and the mean/std of meta/.
        name = "unet.downs.0.0.ffn.linear1.weight"
        assert torch.equal(f.get_tensor(name), model.state_dict()[name])
        raw = torch.load(small["ckpt"], map_location="cpu", weights_only=True, mmap=True)["encoder"][name]
        assert not torch.equal(f.get_tensor(name), raw)
        np.testing.assert_array_equal(
            f.get_tensor("meta.mean").numpy(), np.load(small["meta"] / "mean.npy").astype(np.float32)
        )
        assert torch.equal(f.get_tensor("clip_model.ln_final.weight"), clip.state_dict()["ln_final.weight"])
    with safe_open(str(small["f16"]), framework="pt") as f:
        assert f.get_tensor("embed_text.weight").dtype == torch.float16
        assert f.get_tensor("meta.std").dtype == torch.float32


def test_converter_reads_averaged_model_and_no_ema(small, tmp_path):
    ckpt = mk.write(tmp_path / "avg", size="small", seed=3, ema=True, ema_format="averaged")
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    assert co.convert(ckpt, tmp_path / "avg" / "meta", a)["entry"] == "model_ema"
    assert co.convert(ckpt, tmp_path / "avg" / "meta", b, use_ema=False)["entry"] == "encoder"
    from safetensors import safe_open

    name = "textTransEncoder.layers.0.linear1.weight"
    with safe_open(str(a), framework="pt") as fa, safe_open(str(small["f32"]), framework="pt") as fs:
        assert torch.equal(fa.get_tensor(name), fs.get_tensor(name))  # same seed: same EMA weights
    with safe_open(str(b), framework="pt") as fb:
        raw = torch.load(ckpt, map_location="cpu", weights_only=True, mmap=True)["encoder"][name]
        assert torch.equal(fb.get_tensor(name), raw)


def test_converter_refuses_other_files(small, tmp_path):
    ckpt = torch.load(small["ckpt"], map_location="cpu", weights_only=True, mmap=True)
    enc = dict(ckpt["encoder"])
    cases = {
        "not-a-checkpoint": ({"state_dict": {"w": torch.zeros(1)}}, "no 'encoder' or 'model_ema'"),
        "no-clip": ({"encoder": {k: v for k, v in enc.items() if not k.startswith("clip_model.")}}, "clip_model"),
        "wrong-shape": ({"encoder": {**enc, "embed_text.bias": torch.zeros(7)}}, "wrong shape: embed_text.bias"),
        "extra-key": ({"encoder": {**enc, "unet.extra.weight": torch.zeros(2)}}, "unexpected: unet.extra.weight"),
        "missing-key": ({"encoder": {k: v for k, v in enc.items() if k != "text_ln.bias"}}, "missing: text_ln.bias"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / f"{name}.tar"
        torch.save(content, path)
        out = tmp_path / f"{name}.safetensors"
        with pytest.raises(co.ConversionError, match=message.replace("(", r"\(").replace("'", "'")):
            co.convert(path, small["meta"], out)
        assert not out.exists()
    junk = tmp_path / "junk.tar"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(co.ConversionError, match="not a torch checkpoint"):
        co.convert(junk, small["meta"], tmp_path / "junk.safetensors")
    bad_meta = tmp_path / "meta"
    bad_meta.mkdir()
    np.save(bad_meta / "mean.npy", np.zeros(262))
    np.save(bad_meta / "std.npy", np.ones(263))
    with pytest.raises(co.ConversionError, match=r"shape \(263,\)"):
        co.convert(small["ckpt"], bad_meta, tmp_path / "m.safetensors")
    # The command line reports the problem and exits 2.
    assert co.main(["--checkpoint", str(junk), "--meta", str(small["meta"]), "--out", str(tmp_path / "x")]) == 2


def test_engine_tokens_match_reference(motionclr_module, small):
    engine = motionclr_module.Engine(str(small["f32"]))
    assert engine.info["text_encoder_path"] == str(small["f32"])
    prompts = PROMPTS + ["A MAN'S kick, 90° & ﬁne “quotes” 🕺", "  spaces\tand\nnew lines  "]
    ref = tokenize(prompts).numpy()
    for p, r in zip(prompts, ref):
        tok = engine.tokenize(p)
        assert list(tok["ids"]) == r.tolist(), p
    words = [w["text"] if isinstance(w, dict) else w[0] for w in engine.tokenize(PROMPTS[0])["words"]]
    assert words[:4] == ["a", "person", "walks", "forward"]
    with pytest.raises(motionclr_module.Error, match="too long"):
        engine.tokenize("walk " * 80)


def _parts_check(motionclr_module, path, model, clip, frames, tol, label):
    """CLIP features, text head and one guided forward of the native file vs the reference."""
    import _motionclr_testing  # the test-only bindings, built beside the package

    parts = _motionclr_testing._OfficialParts(str(path), 2)
    feats_ref, cond_ref = reference_cond(model, clip, PROMPTS)
    errs = {}
    feats = [parts.clip_features(p) for p in PROMPTS]
    errs["clip"] = max(nmse(f, r) for f, r in zip(feats, feats_ref.numpy()))
    conds = [parts.text_condition(f) for f in feats]
    errs["text_head"] = max(nmse(c, r) for c, r in zip(conds, cond_ref.numpy()))
    rng = np.random.default_rng(11)
    x = rng.standard_normal((2, frames, 263)).astype(np.float32)
    ts = [937, 301]
    y = parts.forward_with_cfg(x, ts, conds, 2.5)
    with torch.no_grad():
        dtype = next(model.parameters()).dtype
        y_ref = model.forward_with_cfg(torch.from_numpy(x).to(dtype), torch.tensor(ts), cond_ref, 2.5).numpy()
    errs["forward"] = nmse(y, y_ref)
    print(f"{label}: " + ", ".join(f"{k} NMSE {v:.3e}" for k, v in errs.items()))
    for k, v in errs.items():
        assert v <= tol, f"{label} {k}: {v:.3e} > {tol:.0e}"
    return parts


def test_release_parts_and_whole_run_fp32(motionclr_module, release):
    model, clip, _ = co.reference_models(release["ckpt"])
    model, clip = model.double(), clip.double()
    parts = _parts_check(motionclr_module, release["f32"], model, clip, 64, 1e-8, "release f32")
    del parts
    gc.collect()
    # A whole 10-step DPM-Solver++ SDE (Karras) run, guidance 2.5, injected noise, 64 frames.
    frames, steps = 64, 10
    rng = np.random.default_rng(2)
    x_init = rng.standard_normal(2 * frames * 263).astype(np.float32)
    noise = rng.standard_normal((steps, 2 * frames * 263)).astype(np.float32)
    engine = motionclr_module.Engine(str(release["f32"]))
    out = engine.generate(
        PROMPTS, frames=frames, steps=steps, sampler="dpmpp-sde", threads=2, initial_noise=x_init, step_noise=noise
    )
    del engine
    gc.collect()
    _, cond = reference_cond(model, clip, PROMPTS)
    ref = reference_run(model, cond, frames, steps, x_init, noise)
    err = nmse(out["normalized"], ref)
    print(f"release f32 whole 10-step run (64 frames, 2 prompts): NMSE {err:.3e}")
    assert err <= 1e-8


def test_small_fp16_and_fp32(motionclr_module, small):
    """fp16 weights computed in fp32: equal to the reference on the same (rounded) weights within
    1e-8; against the float32 weights' outputs (the weights' rounding) within 1e-4 for one
    forward and 1e-3 for a whole 10-step run, which amplifies it."""
    model32, clip32, _ = co.reference_models(small["ckpt"])
    model32, clip32 = model32.double(), clip32.double()
    _parts_check(motionclr_module, small["f32"], model32, clip32, 40, 1e-8, "small f32")
    model16, clip16 = [rounded_to_fp16(m) for m in co.reference_models(small["ckpt"])[:2]]
    _parts_check(motionclr_module, small["f16"], model16, clip16, 40, 1e-8, "small f16 vs rounded reference")
    _parts_check(motionclr_module, small["f16"], model32, clip32, 40, 1e-4, "small f16 vs f32 reference")

    frames, steps = 40, 10
    rng = np.random.default_rng(4)
    x_init = rng.standard_normal(2 * frames * 263).astype(np.float32)
    noise = rng.standard_normal((steps, 2 * frames * 263)).astype(np.float32)
    _, cond32 = reference_cond(model32, clip32, PROMPTS)
    _, cond16 = reference_cond(model16, clip16, PROMPTS)
    ref32 = reference_run(model32, cond32, frames, steps, x_init, noise)
    ref16 = reference_run(model16, cond16, frames, steps, x_init, noise)
    for path, ref, tol, label in (
        (small["f32"], ref32, 1e-8, "f32"),
        (small["f16"], ref16, 1e-8, "f16 vs rounded reference"),
        (small["f16"], ref32, 1e-3, "f16 vs f32 reference"),
    ):
        engine = motionclr_module.Engine(str(path))
        out = engine.generate(
            PROMPTS, frames=frames, steps=steps, sampler="dpmpp-sde", threads=2, initial_noise=x_init, step_noise=noise
        )
        err = nmse(out["normalized"], ref)
        print(f"small whole run {label}: NMSE {err:.3e}")
        assert err <= tol


def test_official_models_default_to_the_authors_sampler(motionclr_module, small):
    from safetensors import safe_open

    with safe_open(str(small["f32"]), framework="pt") as f:
        assert f.metadata()["default_sampler"] == "dpmpp-sde"
    engine = motionclr_module.Engine(str(small["f32"]))
    kw = dict(frames=24, seed=3, steps=3, threads=2)
    auto = engine.generate("a man walks.", **kw)["normalized"]
    assert np.array_equal(auto, engine.generate("a man walks.", sampler="dpmpp-sde", **kw)["normalized"])
    assert not np.array_equal(auto, engine.generate("a man walks.", sampler="dpmpp", **kw)["normalized"])


def test_converted_official_model_has_no_vocabulary(motionclr_module, small):
    """The released checkpoint carries no vocabulary of its data: no coverage check, no coverage
    warning (docs/coverage.md), and info says so; the language check still applies."""
    engine = motionclr_module.Engine(str(small["f32"]))
    assert engine.info["has_vocabulary"] is False and engine.known_actions == []
    c = engine.coverage("a person does a cartwheel")
    assert not c["checked"] and not c["flagged"] and not c["warning"] and c["message"] == ""
    out = engine.generate(["a person does a cartwheel", "una persona salta y luego se sienta"], frames=24, steps=1)
    assert [r["warning"] for r in out["coverage"]] == [False, True]
    assert [r["non_english"] for r in out["coverage"]] == [False, True]
