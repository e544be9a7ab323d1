"""Trainer for the reference MotionCLR (spec section 6, scaled to the data and the hardware).

    python -m training.train --config training/configs/default.json --run runs/default
    torchrun --nproc_per_node=N -m training.train --config ... --run ...   (several GPUs)

AdamW, EMA, gradient clipping, per-sample condition dropout, masked x0 loss, resumable
checkpoints (runs/<name>/ckpt.pt, written every few minutes and at the end), a progress bar with
ETA and loss. CPU by default, CUDA when present, DistributedDataParallel under torchrun.
The frozen text encoder runs once over every caption of the split; its features are cached.
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
import os
import pathlib
import random
import sys
import time

import numpy as np
import torch
import torch.distributed as dist

from training import diffusion
from training.geometric_loss import geometric_losses
from training.motionclr_model import MotionCLR, MotionCLRConfig


def load_config(path: pathlib.Path) -> dict:
    cfg = json.loads(pathlib.Path(path).read_text())
    cfg.setdefault("train", {})
    cfg.setdefault("model", {})
    cfg.setdefault("data", {})
    return cfg


def make_dataset(data_cfg: dict, split: str, max_frames: int):
    from training.data.datasets import BandaiDataset, HumanML3DDataset

    kind = data_cfg.get("kind", "bandai")
    if kind == "humanml3d":
        return HumanML3DDataset(pathlib.Path(data_cfg["root"]), split, max_frames)
    root = data_cfg.get("root")
    if not root:
        from training.data.build_dataset import build, default_source

        root = build(default_source(), pathlib.Path(data_cfg.get("cache", ".cache/dataset")))
    return BandaiDataset(pathlib.Path(root), split, max_frames)


class CaptionFeatures:
    """Frozen-encoder features of every caption, computed once and cached on disk (float16)."""

    def __init__(self, captions: list, encoder_name: str, max_tokens: int, cache_dir: pathlib.Path):
        import hashlib

        key = hashlib.sha1(("\n".join(captions) + encoder_name + str(max_tokens)).encode()).hexdigest()[:12]
        path = cache_dir / f"text-{encoder_name}-{key}.pt"
        self.index = {c: i for i, c in enumerate(captions)}
        if path.exists():
            self.features = torch.load(path)
            return
        from training.text_encoders import MiniLMEncoder

        if encoder_name != "minilm":
            raise ValueError(f"caption feature cache supports the minilm encoder, not {encoder_name!r}")
        enc = MiniLMEncoder(max_tokens=max_tokens)
        # Encoding tens of thousands of captions is a one-off: use every core for it, then give
        # the trainer back its thread setting.
        threads = torch.get_num_threads()
        torch.set_num_threads(max(threads, os.cpu_count() or 1))
        chunks = []
        with torch.no_grad():
            for i in range(0, len(captions), 256):
                feats, _ = enc.encode(captions[i : i + 256])
                chunks.append(feats.half())
        self.features = torch.cat(chunks)
        torch.set_num_threads(threads)
        cache_dir.mkdir(parents=True, exist_ok=True)
        torch.save(self.features, path)

    def lookup(self, captions: list) -> torch.Tensor:
        return self.features[[self.index[c] for c in captions]].float()


def collate(samples: list, multiple: int) -> tuple:
    caps = [s[0] for s in samples]
    lengths = torch.tensor([s[2] for s in samples])
    # Pad to the batch's longest clip (rounded to the U-Net multiple): cheaper than 196 on CPU.
    t = int(math.ceil(lengths.max().item() / multiple) * multiple)
    x = torch.zeros(len(samples), t, samples[0][1].shape[1])
    for i, s in enumerate(samples):
        x[i, : s[2]] = torch.from_numpy(s[1])
    return caps, x, lengths


def masked_mse(pred, target, lengths):
    mask = (torch.arange(pred.shape[1], device=pred.device)[None] < lengths.to(pred.device)[:, None]).float()
    per_frame = ((pred - target) ** 2).mean(-1)
    return ((per_frame * mask).sum(1) / mask.sum(1)).mean()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=pathlib.Path, required=True)
    parser.add_argument("--run", type=pathlib.Path, required=True, help="run folder (checkpoints, log)")
    parser.add_argument("--max-steps", type=int, default=None, help="override train.steps")
    parser.add_argument("--max-minutes", type=float, default=None, help="stop cleanly after this wall time")
    parser.add_argument(
        "--max-cpu-minutes",
        type=float,
        default=None,
        help="stop cleanly after this much process CPU time (a budget that a busy machine does not skew)",
    )
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--export", type=pathlib.Path, default=None, help="write fp16 safetensors at the end")
    parser.add_argument(
        "--init-from",
        type=pathlib.Path,
        default=None,
        help="start from exported weights (e.g. models/motionclr-default.safetensors) when the run has no checkpoint",
    )
    args = parser.parse_args(argv)

    cfg = load_config(args.config)
    tc = cfg["train"]
    distributed = "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1
    if distributed:
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if distributed else 0
    world = dist.get_world_size() if distributed else 1
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    if args.threads:
        torch.set_num_threads(args.threads)
    seed = int(tc.get("seed", 0)) + rank
    torch.manual_seed(seed)
    rng = random.Random(seed)

    mcfg = MotionCLRConfig.from_dict(cfg["model"])
    max_frames = int(tc.get("max_frames", mcfg.max_frames))
    data = make_dataset(cfg["data"], "train", max_frames)
    text = CaptionFeatures(data.captions(), mcfg.text_encoder, mcfg.max_tokens, pathlib.Path(".cache/text"))
    weights = data.sampling_weights(cfg["data"].get("balance"))
    if weights is not None and rank == 0:
        shares = sorted(data.group_shares.items(), key=lambda kv: -kv[1])
        print("sampling shares: " + ", ".join(f"{g} {s:.3f}" for g, s in shares), flush=True)

    cumulative = list(itertools.accumulate(weights)) if weights is not None else None
    population = range(len(data))

    def pick() -> int:
        return rng.choices(population, cum_weights=cumulative)[0] if cumulative else rng.randrange(len(data))

    model = MotionCLR(mcfg).to(device)
    ema = copy.deepcopy(model).eval().requires_grad_(False)
    opt = torch.optim.AdamW(
        model.parameters(), lr=float(tc.get("lr", 2e-4)), weight_decay=float(tc.get("weight_decay", 0.01))
    )
    steps_total = int(args.max_steps or tc.get("steps", 20000))
    warmup = int(tc.get("warmup", 500))
    batch = int(tc.get("batch_size", 64)) // world
    ema_decay = float(tc.get("ema_decay", 0.999))
    clip = float(tc.get("grad_clip", 1.0))
    micro = int(tc.get("micro_batches", 4))
    acp = diffusion.alphas_cumprod()
    # Optional geometric losses on the recovered joints (training/geometric_loss.py): weights 0
    # leave the plain feature loss of the reference recipe.
    foot_w = float(tc.get("foot_loss", 0.0))
    vel_w = float(tc.get("velocity_loss", 0.0))
    mean_t = torch.tensor(data.mean, device=device)
    std_t = torch.tensor(data.std, device=device)

    def lr_at(step):  # linear warmup then cosine decay to 10%
        if step < warmup:
            return (step + 1) / warmup
        p = min(1.0, (step - warmup) / max(1, steps_total - warmup))
        return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * p))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_at)
    args.run.mkdir(parents=True, exist_ok=True)
    ckpt_path = args.run / "ckpt.pt"
    step = 0
    if ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["opt"])
        sched.load_state_dict(ck["sched"])
        step = ck["step"]
        rng.setstate(ck["py_rng"])
        torch.set_rng_state(ck["torch_rng"])
        print(f"resumed {ckpt_path} at step {step}", flush=True)
    elif args.init_from:
        # Sessions lose runs/ but keep the committed model: continue from its (EMA) weights.
        from training.export import load_exported

        init, _, _, init_meta = load_exported(args.init_from)
        model.load_state_dict(init.state_dict())
        ema.load_state_dict(init.state_dict())
        step = int(init_meta.get("train_steps", 0))
        for _ in range(step):
            sched.step()
        print(f"initialised from {args.init_from} at step {step}", flush=True)

    train_model = torch.nn.parallel.DistributedDataParallel(model) if distributed else model
    meta = {
        "license": "CC BY-NC 4.0 (weights trained on the Bandai-Namco-Research-Motiondataset, CC BY-NC 4.0)",
        "attribution": "Bandai Namco Research Inc., Bandai-Namco-Research-Motiondataset",
        "model_name": cfg.get("name", args.config.stem),
    }
    if "guidance" in cfg.get("sampling", {}):  # what the engine samples this model with by default
        meta["default_guidance"] = cfg["sampling"]["guidance"]

    def save():
        if rank != 0:
            return
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save(
            {
                "model": model.state_dict(), "ema": ema.state_dict(), "opt": opt.state_dict(),
                "sched": sched.state_dict(), "step": step, "config": json.loads(mcfg.to_json()),
                "mean": data.mean, "std": data.std, "py_rng": rng.getstate(),
                "torch_rng": torch.get_rng_state(), "metadata": meta, "train_config": cfg,
            },
            tmp,
        )  # fmt: skip
        os.replace(tmp, ckpt_path)  # atomic: a crash never leaves a half-written checkpoint

    from tqdm import tqdm

    bar = tqdm(total=steps_total, initial=step, desc="train", unit="it", file=sys.stdout,
               mininterval=10, disable=rank != 0)  # fmt: skip
    start = time.time()
    cpu_start = time.process_time()
    last_save = time.time()
    log = open(args.run / "loss.log", "a") if rank == 0 else None
    multiple = 2**mcfg.levels
    model.train()
    while step < steps_total:
        samples = [data.sample(pick(), rng) for _ in range(batch)]
        # Length-sorted micro-batches, each padded only to its own longest clip: attention cost
        # grows with T^2, so this is several times cheaper than padding everything to 196.
        samples.sort(key=lambda s: s[2])
        opt.zero_grad(set_to_none=True)
        loss_sum = 0.0
        for chunk in np.array_split(np.arange(len(samples)), min(micro, len(samples))):
            caps, x0, lengths = collate([samples[i] for i in chunk], multiple)
            x0 = x0.to(device)
            tokens = text.lookup(caps).to(device)
            t = torch.randint(0, diffusion.NUM_TRAIN_TIMESTEPS, (x0.shape[0],), device=device)
            xt = diffusion.add_noise(x0, torch.randn_like(x0), t, acp)
            pred = train_model(xt, t, tokens)
            loss = masked_mse(pred, x0, lengths)
            if foot_w or vel_w:
                geo = geometric_losses(pred, x0, lengths, mean_t, std_t)
                loss = loss + foot_w * geo["foot"] + vel_w * geo["velocity"]
            loss = loss * (len(chunk) / len(samples))
            loss.backward()
            loss_sum += loss.item()
        loss = torch.tensor(loss_sum)
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        opt.step()
        sched.step()
        step += 1
        with torch.no_grad():
            d = min(ema_decay, (1 + step) / (10 + step))  # short warm-up of the average
            for pe, pm in zip(ema.parameters(), model.parameters()):
                pe.mul_(d).add_(pm.detach(), alpha=1 - d)
        if rank == 0:
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.4f}", lr=f"{sched.get_last_lr()[0]:.2e}", refresh=False)
            log.write(f"{step}\t{loss.item():.5f}\t{time.time() - start:.1f}\n")
            if step % 50 == 0:
                log.flush()
        if time.time() - last_save > float(tc.get("save_minutes", 5)) * 60:
            save()
            last_save = time.time()
        if args.max_minutes and time.time() - start > args.max_minutes * 60:
            print(f"\nstopping after {args.max_minutes} minutes at step {step}", flush=True)
            break
        if args.max_cpu_minutes and time.process_time() - cpu_start > args.max_cpu_minutes * 60:
            print(f"\nstopping after {args.max_cpu_minutes} CPU minutes at step {step}", flush=True)
            break
    save()
    bar.close()
    if rank == 0 and args.export:
        from training.export import export_model

        export_model(ema.cpu(), args.export, data.mean, data.std, "f16", meta | {"train_steps": step})
        print(f"exported {args.export}")
    if distributed:
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
