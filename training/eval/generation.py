"""Text-to-motion for evaluation: the native engine when importable, else the PyTorch reference.

Both return de-normalised 263-d features [rows, frames, 263]. Joints are recovered from those
features by the same NumPy code for real and generated motions, so the physical metrics compare
like with like (the engine's display smoothing of joints is not applied to either).
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]


def import_engine():
    """The native module, looking in build/python when it is not already on the path."""
    try:
        import motionclr
    except ImportError:
        candidate = REPO / "build" / "python"
        if not candidate.is_dir():
            return None
        sys.path.append(str(candidate))
        try:
            import motionclr
        except ImportError:
            sys.path.remove(str(candidate))
            return None
    return motionclr


def engine_joints(model: pathlib.Path, prompts: list, threads: int, frames: int, seeds) -> dict:
    """{seed: joints [rows, frames, 22, 3]} of the native engine's takes of `prompts` at the file's
    own guidance, unsmoothed (the kinematic checks: training.eval.probe, training.eval.new_actions)."""
    from training.data import skeleton

    motionclr = import_engine()
    if motionclr is None:
        raise SystemExit("the native motionclr module is not importable (build it: bash native/tools/build.sh)")
    engine = motionclr.Engine(str(model))
    out = {}
    for seed in seeds:
        feats = np.asarray(
            engine.generate(prompts, frames=frames, seed=seed, threads=threads, smooth=False)["features"]
        )
        out[seed] = np.stack([skeleton.features_to_joints(f) for f in feats.astype(np.float64)])
    return out


def model_default_guidance(model: pathlib.Path) -> float:
    """The guidance the engine uses for this file when none is given (its default_guidance
    metadata, else the released app's 2.5)."""
    from safetensors import safe_open

    with safe_open(str(model), "np") as f:
        return float((f.metadata() or {}).get("default_guidance", 2.5))


class EngineGenerator:
    name = "engine"

    def __init__(self, model: pathlib.Path, threads: int, steps: int, sampler: str, guidance: float, module=None):
        module = module or import_engine()
        if module is None:
            raise ImportError("the native motionclr module is not importable")
        self.engine = module.Engine(str(model))
        self.kw = dict(steps=steps, sampler=sampler, guidance=guidance, threads=threads, smooth=False)
        self.max_frames = int(self.engine.max_frames)

    def __call__(self, prompts: list, frames: int, seed: int) -> np.ndarray:
        out = self.engine.generate(list(prompts), frames=frames, seed=seed, **self.kw)
        return np.asarray(out["features"], np.float32)


class TorchGenerator:
    name = "torch"

    def __init__(self, model: pathlib.Path, threads: int, steps: int, sampler: str, guidance: float):
        import torch

        from training.model.io import load_exported
        from training.model.text_encoders import make_text_encoder

        torch.set_num_threads(threads)
        self.model, self.mean, self.std, _ = load_exported(model)
        cfg = self.model.cfg
        self.encoder = make_text_encoder(cfg.text_encoder, max_tokens=cfg.max_tokens)
        self.steps, self.sampler = steps, sampler
        self.guidance = model_default_guidance(model) if guidance is None else guidance
        self.max_frames = cfg.max_frames

    def __call__(self, prompts: list, frames: int, seed: int) -> np.ndarray:
        import torch

        from training.model.diffusion import sample

        with torch.no_grad():
            tokens, _ = self.encoder.encode(list(prompts))
            cond = self.model.encode_text(tokens)
            g = torch.Generator().manual_seed(seed)
            x = sample(self.model, cond, frames, self.steps, self.sampler, self.guidance, generator=g)
        return x.numpy() * self.std + self.mean


def make_generator(model: pathlib.Path, backend: str = "auto", threads: int = 2, steps: int = 10,
                   sampler: str = "dpmpp", guidance: float | None = None):  # fmt: skip
    """backend: "engine", "torch" or "auto" (the engine if it imports and loads the model, else torch)."""
    if backend in ("auto", "engine"):
        try:
            return EngineGenerator(model, threads, steps, sampler, guidance)
        except Exception as exc:  # noqa: BLE001 - any engine failure falls back in auto mode
            if backend == "engine":
                raise
            print(f"native engine unavailable ({exc}); using the PyTorch reference", file=sys.stderr)
    if backend not in ("auto", "torch"):
        raise ValueError(f"unknown backend {backend!r}; choose auto, engine or torch")
    return TorchGenerator(model, threads, steps, sampler, guidance)


def generate_grouped(generate, prompts: list, lengths: list, seed: int, rows_per_call: int = 32,
                     progress=None) -> list:  # fmt: skip
    """One motion per (prompt, length), batching prompts of equal length into one call.

    Calls are made in increasing length order and call k uses seed + k, so the output depends
    only on the inputs and the seed. Returns features [length_i, 263] in the input order.
    """
    out = [None] * len(prompts)
    by_length = {}
    for i, n in enumerate(lengths):
        by_length.setdefault(int(n), []).append(i)
    calls = [
        (n, idx[s : s + rows_per_call])
        for n, idx in sorted(by_length.items())
        for s in range(0, len(idx), rows_per_call)
    ]
    done = 0
    for k, (n, idx) in enumerate(calls):
        feats = generate([prompts[i] for i in idx], n, seed + k)
        for r, i in enumerate(idx):
            out[i] = feats[r]
        done += len(idx)
        if progress:
            progress(done, len(prompts))
    return out
