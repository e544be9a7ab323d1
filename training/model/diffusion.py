"""Diffusion schedule for training and the reference sampling loop (diffusers' schedulers).

Training follows spec section 3.1: DDPM, 1000 steps, linear betas 1e-4..0.02, the network
predicts x0. Sampling uses diffusers' own schedulers, so the reference loop is the exact
behaviour the native samplers are checked against.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

NUM_TRAIN_TIMESTEPS = 1000


def alphas_cumprod() -> torch.Tensor:
    # float32 linspace then cumprod, as diffusers computes it
    betas = torch.linspace(1e-4, 0.02, NUM_TRAIN_TIMESTEPS, dtype=torch.float32)
    return torch.cumprod(1.0 - betas, dim=0)


def add_noise(x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor, acp: torch.Tensor) -> torch.Tensor:
    a = acp.to(x0.device)[t].view(-1, *([1] * (x0.dim() - 1)))
    return a.sqrt() * x0 + (1 - a).sqrt() * noise


def make_scheduler(name: str, steps: int):
    from diffusers import DDIMScheduler, DPMSolverMultistepScheduler

    common = dict(num_train_timesteps=NUM_TRAIN_TIMESTEPS, beta_schedule="linear", prediction_type="sample")
    if name == "ddim":
        sched = DDIMScheduler(clip_sample=False, **common)
    elif name in ("dpmpp", "dpmpp-sde"):
        algo = "sde-dpmsolver++" if name == "dpmpp-sde" else "dpmsolver++"
        sched = DPMSolverMultistepScheduler(algorithm_type=algo, use_karras_sigmas=True, **common)
    else:
        raise ValueError(f"unknown sampler {name!r}; choose ddim, dpmpp or dpmpp-sde")
    sched.set_timesteps(steps)
    return sched


@torch.no_grad()
def sample(
    model,
    cond: torch.Tensor,
    frames: int,
    steps: int = 10,
    sampler: str = "dpmpp",
    guidance: float = 2.5,
    generator: torch.Generator | None = None,
    x_init: torch.Tensor | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> torch.Tensor:
    """Guided generation of normalised features [B, frames, F] from condition tokens [B, N, D]."""
    sched = make_scheduler(sampler, steps)
    b = cond.shape[0]
    x = x_init if x_init is not None else torch.randn(b, frames, model.cfg.input_feats, generator=generator)
    for i, t in enumerate(sched.timesteps):
        tt = torch.full((b,), int(t), dtype=torch.long)
        x0 = model.forward_with_cfg(x, tt, cond, guidance) if guidance != 1.0 else model(x, tt, cond=cond)
        x = sched.step(x0, t, x, generator=generator).prev_sample
        if progress:
            progress(i + 1, steps)
    return x
