"""The training loop of the reference MotionCLR (spec section 6, scaled to the data and the hardware).

The command is training/train.py (`python -m training.train`); this module is what it runs, so the
GPU benchmark (training/gpu_run.py) and tests drive the same loop.

AdamW, EMA, gradient clipping, per-sample condition dropout, masked x0 loss, resumable
checkpoints (<run dir>/ckpt.pt, written every few minutes and at the end), a progress bar with
ETA and loss. CPU by default, CUDA when present, DistributedDataParallel under torchrun.
The frozen text encoder runs once over every caption of the split; its features are cached.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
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

from training.config import DataConfig, TrainingConfig
from training.losses import UPPER_BODY_FEATURES, geometric_losses, masked_mse, masked_mse_rows
from training.model import diffusion
from training.model.motionclr import MotionCLR


@dataclasses.dataclass
class RunOptions:
    """What the command line adds to a config: where the run lives and when it stops."""

    run_dir: pathlib.Path
    max_steps: int | None = None  # overrides train.steps (the schedule's length)
    until_step: int | None = None  # stop after this step, keeping the schedule of train.steps
    max_minutes: float | None = None
    max_cpu_minutes: float | None = None
    threads: int | None = None
    export: pathlib.Path | None = None
    init_from: pathlib.Path | None = None
    model_name: str = "motionclr"  # metadata model_name when the config has no "name"
    # With init_from: start a schedule of its own at step 0 (a fine-tune) instead of continuing the
    # file's at its train_steps; the EMA then keeps its full decay from the first step.
    restart_schedule: bool = False
    # When the run has no checkpoint: continue another run's checkpoint (weights, EMA, optimiser
    # moments, sample counts) under this config's schedule from step 0, at this config's lr. A new
    # recipe (shares, lr, teachers) from where an earlier run got to, without losing Adam's state.
    fork_from: pathlib.Path | None = None
    metadata: dict | None = None  # replaces entries of the checkpoint's (and export's) metadata


def _load_fork(model, ema, opt, ck) -> list:
    """Loads a checkpoint into a model that may have more tensors than it (the grown model's
    wholly new ones, training/grow.py NEW_TENSORS, at their zero start). Returns their names.

    Adam's state is by position in the parameter list; the new tensors come last (they are
    registered after every block), so the old state lines up and theirs starts empty."""
    from training.grow import NEW_TENSORS

    missing, unexpected = model.load_state_dict(ck["model"], strict=False)
    wrong = [n for n in missing if not n.startswith(NEW_TENSORS)]
    if wrong or unexpected:
        raise ValueError(
            f"--fork-from: the checkpoint is another network (missing {wrong[:3]}, extra {unexpected[:3]})"
        )
    ema.load_state_dict(ck["ema"], strict=False)
    state = copy.deepcopy(ck["opt"])
    groups = opt.state_dict()["param_groups"]
    if len(groups) != len(state["param_groups"]):
        raise ValueError("--fork-from: the checkpoint's optimiser has other parameter groups")
    names = {id(p): n for n, p in model.named_parameters()}
    for saved, now, live in zip(state["param_groups"], groups, opt.param_groups):
        tail = [names[id(p)] for p in live["params"][len(saved["params"]) :]]
        if len(now["params"]) < len(saved["params"]) or not all(n.startswith(NEW_TENSORS) for n in tail):
            raise ValueError("--fork-from: the checkpoint's optimiser holds other parameters")
        saved["params"] = now["params"]
    opt.load_state_dict(state)
    return sorted(missing)


def make_dataset(data_cfg: DataConfig, split: str, max_frames: int):
    from training.data.datasets import BandaiDataset, HumanML3DDataset

    if data_cfg.kind == "humanml3d":
        return HumanML3DDataset(pathlib.Path(data_cfg.root), split, max_frames)
    if data_cfg.kind == "mixture":
        from training.data.datasets import mixture_from_config

        return mixture_from_config(data_cfg, split, max_frames)
    root = data_cfg.root
    if not root:
        from training.data.build_dataset import build, default_source

        root = build(default_source(), pathlib.Path(data_cfg.cache))
    ds = BandaiDataset(pathlib.Path(root), split, max_frames)
    if data_cfg.stats:  # a fine-tune that must keep its model's normalisation (a grown model's base)
        from training.data.datasets import load_stats

        ds.mean, ds.std = load_stats(pathlib.Path(data_cfg.stats))
    return ds


class CaptionFeatures:
    """Frozen-encoder features of every caption, computed once and cached on disk (float16).

    A cache file holds the captions with their features, so a caption set that changes a little
    (a new dataset version) encodes only its new captions and takes the rest from the caches
    already there: encoding all of them costs tens of minutes of CPU."""

    def __init__(self, captions: list, encoder_name: str, max_tokens: int, cache_dir: pathlib.Path):
        import hashlib

        key = hashlib.sha1(("\n".join(captions) + encoder_name + str(max_tokens)).encode()).hexdigest()[:12]
        path = cache_dir / f"text-{encoder_name}-{key}.pt"
        self.index = {c: i for i, c in enumerate(captions)}
        if path.exists():
            payload = torch.load(path)
            self.features = payload["features"] if isinstance(payload, dict) else payload
            return
        if encoder_name != "minilm":
            raise ValueError(f"caption feature cache supports the minilm encoder, not {encoder_name!r}")
        known = self._known_features(cache_dir, encoder_name, max_tokens, set(captions))
        missing = [c for c in captions if c not in known]
        encoded = self._encode(missing, max_tokens) if missing else None
        if known:
            print(f"caption features: {len(captions) - len(missing)} from earlier caches, {len(missing)} encoded",
                  flush=True)  # fmt: skip
        if known:
            new = {c: i for i, c in enumerate(missing)}
            self.features = torch.stack([encoded[new[c]] if c in new else known[c] for c in captions])
        else:
            self.features = encoded  # nothing to merge: no second copy of tens of thousands of rows
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        payload = {"encoder": encoder_name, "max_tokens": max_tokens, "captions": list(captions),
                   "features": self.features}  # fmt: skip
        torch.save(payload, tmp)
        os.replace(tmp, path)  # another process reading the cache never sees half a file

    @staticmethod
    def _known_features(cache_dir: pathlib.Path, encoder_name: str, max_tokens: int, wanted: set) -> dict:
        """caption -> features from the other cache files of this encoder and length (files of the
        older format, a bare tensor without its captions, cannot be matched and are skipped)."""
        known = {}
        for other in sorted(cache_dir.glob(f"text-{encoder_name}-*.pt")):
            try:
                payload = torch.load(other)
            except Exception:  # a damaged cache is only a lost shortcut
                continue
            if not isinstance(payload, dict) or payload.get("max_tokens") != max_tokens:
                continue
            for c, f in zip(payload["captions"], payload["features"]):
                if c in wanted and c not in known:
                    known[c] = f
            if len(known) == len(wanted):  # each cache is a large file: read no more than needed
                break
        return known

    @staticmethod
    def _encode(captions: list, max_tokens: int) -> torch.Tensor:
        from training.model.text_encoders import MiniLMEncoder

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
        torch.set_num_threads(threads)
        return torch.cat(chunks)

    def lookup(self, captions: list) -> torch.Tensor:
        return self.features[[self.index[c] for c in captions]].float()


def freeze(model: torch.nn.Module, prefixes) -> list:
    """Keeps the parameters whose names start with one of `prefixes` fixed (no gradient, no
    optimiser state, no weight decay) and returns the others. Every prefix must name at least one
    parameter: a misspelt one would silently train what it meant to keep."""
    params = []
    used = set()
    for name, p in model.named_parameters():
        hit = [q for q in prefixes if name == q or name.startswith(q + ".")]
        used.update(hit)
        p.requires_grad_(not hit)
        if not hit:
            params.append(p)
    unknown = sorted(set(prefixes) - used)
    if unknown:
        raise ValueError(f"train.frozen {unknown} name no parameter of the model")
    return params


def collate(samples: list, multiple: int) -> tuple:
    caps = [s[0] for s in samples]
    lengths = torch.tensor([s[2] for s in samples])
    # Pad to the batch's longest clip (rounded to the U-Net multiple): cheaper than 196 on CPU.
    t = int(math.ceil(lengths.max().item() / multiple) * multiple)
    x = torch.zeros(len(samples), t, samples[0][1].shape[1])
    for i, s in enumerate(samples):
        x[i, : s[2]] = torch.from_numpy(s[1])
    return caps, x, lengths


def step_seed(seed: int, step: int, part: int) -> int:
    """A seed for one part of one step, the same on every rank and for every world size."""
    return (seed * 1_000_003 + step) * 1_009 + part


def global_batch(data, pick, seed: int, step: int, batch: int, chunks: int) -> tuple[list, list, list]:
    """The step's whole batch (every rank draws the same), its length-sorted micro-batches and
    the dataset index of each sample.

    Everything random about a step (which motions, their crops and captions, then per micro-batch
    the timesteps, the noise and the condition dropout) comes from generators seeded by the step,
    so a run does not depend on how many processes share it: rank r trains micro-batches r, r+W,
    r+2W, ... of the same global partition. This is the sharding (DistributedSampler with
    set_epoch does the same job for epoch-based loaders; these runs sample by step), it lets a
    checkpoint resume with another world size, and a 2-process run matches a 1-process one.
    """
    pick_rng = random.Random(step_seed(seed, step, 0))
    indices = [pick(pick_rng) for _ in range(batch)]
    samples = [data.sample(i, random.Random(step_seed(seed, step, 1 + k))) for k, i in enumerate(indices)]
    # Length-sorted micro-batches, each padded only to its own longest clip: attention cost
    # grows with T^2, so this is several times cheaper than padding everything to 196.
    order = sorted(range(batch), key=lambda k: samples[k][2])
    return samples, [list(c) for c in np.array_split(np.array(order), chunks)], indices


class Teacher:
    """The x0 predictions of a frozen exported model, for the samples of the groups it keeps.

    The teacher was trained with its own feature statistics, which differ from a newer dataset's
    (up to 0.3 standard deviations), so it gets the same clip under the same noise in its own
    normalisation, and its answer is mapped back to the student's."""

    def __init__(self, path, groups, data_groups: list, mean: np.ndarray, std: np.ndarray, device, pose_groups=()):
        from training.model.io import load_exported

        model, t_mean, t_std, _ = load_exported(pathlib.Path(path))
        self.model = model.to(device).eval().requires_grad_(False)
        for key, names in (("teacher_groups", groups), ("teacher_pose_groups", pose_groups)):
            unknown = sorted(set(names) - set(data_groups))
            if unknown:
                raise ValueError(f"train.{key} {unknown} are not groups of the data ({sorted(set(data_groups))})")
        if set(groups) & set(pose_groups):
            raise ValueError(
                f"groups {sorted(set(groups) & set(pose_groups))} are in both train.teacher_groups and train.teacher_pose_groups"
            )
        self.keep = set(groups)
        self.pose = set(pose_groups)
        self.data_groups = data_groups
        to = lambda a: torch.tensor(np.asarray(a, np.float32), device=device)  # noqa: E731
        self.scale = to(std) / to(t_std)  # student-normalised x -> teacher-normalised: x * scale + shift
        self.shift = (to(mean) - to(t_mean)) / to(t_std)

    def rows(self, indices: list) -> list:
        """Positions (in `indices`) of the samples whose group the teacher keeps."""
        return [k for k, i in enumerate(indices) if self.data_groups[i] in self.keep]

    def pose_rows(self, indices: list) -> list:
        """Positions of the samples whose upper-body posture the teacher keeps."""
        return [k for k, i in enumerate(indices) if self.data_groups[i] in self.pose]

    @torch.no_grad()
    def predict(self, x0, noise, t, tokens, lengths, cond_indices, acp, hidden=None, hook=None) -> torch.Tensor:
        """hidden, hook: an attention edit (training/edit_distill.py) the teacher answers under."""
        mask = (torch.arange(x0.shape[1], device=x0.device)[None] < lengths.to(x0.device)[:, None]).float()[..., None]
        x0_t = (x0 * self.scale + self.shift) * mask
        xt_t = diffusion.add_noise(x0_t, noise, t, acp)
        with self.model.attention_hooked(hook):
            out = self.model.forward_unet(xt_t, t, self.model.encode_text(tokens, hidden), cond_indices)
        return (out - self.shift) / self.scale


def edited_rows_loss(model, teacher, encoder, rng, kept, count, caps, x0, noise, xt, t, lengths, acp):
    """Sum over up to `count` of the kept rows of the student's error against the teacher, both
    answering the row under the same random attention edit (training/edit_distill.py)."""
    from training import edit_distill

    rows = rng.sample(kept, min(count, len(kept)))
    edits = [edit_distill.draw(encoder, caps[k], rng) for k in rows]
    hidden = edit_distill.hidden(edits)
    tokens, _ = encoder.encode([caps[k] for k in rows], hidden=hidden)
    tokens = tokens.to(x0.device)
    hook = edit_distill.make_hook(edits, tokens.shape[1])
    every = torch.arange(len(rows), device=x0.device)
    target = teacher.predict(x0[rows], noise[rows], t[rows], tokens, lengths[rows], every, acp, hidden, hook)
    with model.attention_hooked(hook):
        pred = model.forward_unet(xt[rows], t[rows], model.encode_text(tokens, hidden), every)
    return masked_mse_rows(pred, target, lengths[rows]).sum()


def check_ranks_agree(model: torch.nn.Module, world: int, rank: int) -> None:
    """Every rank must hold the same weights after the same steps (DDP averages the gradients and
    the optimiser is deterministic): compares a float64 checksum of every parameter tensor."""
    sums = torch.stack([p.detach().double().sum() for p in model.parameters()]).cpu()
    gathered = [torch.zeros_like(sums) for _ in range(world)]
    dist.all_gather(gathered, sums)
    worst = max(float((g - gathered[0]).abs().max()) for g in gathered)
    if rank == 0:
        print(f"weights agree across {world} ranks: max checksum difference {worst:.3g}", flush=True)
    if worst != 0.0:
        raise RuntimeError(f"ranks hold different weights (checksum difference {worst:.3g})")


def train(cfg: TrainingConfig, args: RunOptions) -> dict:
    """Runs (or resumes) the training in args.run_dir. Returns this sitting's numbers on rank 0
    and the others: steps, the wall seconds of each step, samples per step, peak memory."""
    tc = cfg.train
    distributed = "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1
    if distributed:
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if distributed else 0
    world = dist.get_world_size() if distributed else 1
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    if args.threads:
        torch.set_num_threads(args.threads)
    seed = tc.seed
    torch.manual_seed(seed)  # the same initial weights on every rank (DDP also broadcasts rank 0's)

    mcfg = cfg.model
    max_frames = tc.max_frames if tc.max_frames is not None else mcfg.max_frames

    def rank0_first(make):
        """Rank 0 builds shared caches (dataset, caption features) before the others read them."""
        if rank == 0:
            out = make()
        if distributed:
            dist.barrier()
        return make() if rank != 0 else out

    data = rank0_first(lambda: make_dataset(cfg.data, "train", max_frames))
    text = rank0_first(
        lambda: CaptionFeatures(data.captions(), mcfg.text_encoder, mcfg.max_tokens, pathlib.Path(".cache/text"))
    )
    balance = cfg.data.balance
    weights = data.sampling_weights(dataclasses.asdict(balance) if balance is not None else None)
    if weights is not None and rank == 0:
        shares = sorted(data.group_shares.items(), key=lambda kv: -kv[1])
        print("sampling shares: " + ", ".join(f"{g} {s:.3f}" for g, s in shares), flush=True)
    cumulative = list(itertools.accumulate(weights)) if weights is not None else None
    population = range(len(data))

    source_of = getattr(data, "source_of", None)  # a mixture: count the draws per source
    sampled: dict = {}

    def pick(rng: random.Random) -> int:
        i = rng.choices(population, cum_weights=cumulative)[0] if cumulative else rng.randrange(len(data))
        if source_of is not None:
            sampled[source_of(i)] = sampled.get(source_of(i), 0) + 1
        return i

    model = MotionCLR(mcfg).to(device)
    teacher = None
    if tc.teacher_loss > 0:
        if not tc.teacher:
            raise ValueError("train.teacher_loss needs train.teacher, the exported model file to keep close to")
        if not getattr(data, "groups", None):
            raise ValueError("train.teacher_loss needs a dataset with sampling groups (the Bandai cache)")
        teacher = Teacher(
            tc.teacher, tc.teacher_groups, data.groups, data.mean, data.std, device, tc.teacher_pose_groups
        )
        if rank == 0:
            print(f"teacher {tc.teacher} (weight {tc.teacher_loss}) on {', '.join(sorted(teacher.keep))}", flush=True)
            if teacher.pose:
                print(f"teacher's upper-body posture on {', '.join(sorted(teacher.pose))}", flush=True)
    elif tc.teacher_pose_groups:
        raise ValueError("train.teacher_pose_groups needs the teacher term (train.teacher and train.teacher_loss)")
    second = None
    if tc.second_teacher:
        if teacher is None:
            raise ValueError("train.second_teacher needs the teacher term (train.teacher and train.teacher_loss)")
        both = set(tc.second_teacher_groups) & (teacher.keep | teacher.pose)
        if both or not tc.second_teacher_groups:
            raise ValueError(
                f"train.second_teacher_groups must name groups of its own (shared with the first teacher: {sorted(both)})"
            )
        second = Teacher(tc.second_teacher, tc.second_teacher_groups, data.groups, data.mean, data.std, device)
        second_weight = tc.teacher_loss if tc.second_teacher_loss is None else tc.second_teacher_loss
        if rank == 0:
            print(
                f"second teacher {tc.second_teacher} (weight {second_weight}) on {', '.join(sorted(second.keep))}",
                flush=True,
            )
    edit_encoder = None
    if tc.teacher_edits:
        if teacher is None:
            raise ValueError("train.teacher_edits needs the teacher term (train.teacher and train.teacher_loss)")
        if distributed:
            raise ValueError("train.teacher_edits runs in one process (its second forward bypasses DDP)")
        from training.model.text_encoders import MiniLMEncoder

        edit_encoder = MiniLMEncoder(max_tokens=mcfg.max_tokens)  # captions re-encoded with the span hidden
    grown = {}
    init_meta = {}
    if args.init_from:
        # The weights a fine-tune starts from (a resumed checkpoint replaces them below); a config
        # with wider FFNs than the file grows them (training/grow.py).
        from training.grow import load_grown
        from training.model.io import load_exported

        init, _, _, init_meta = load_exported(args.init_from)
        grown = load_grown(model, init.state_dict())
        del init
    new_only = None
    if tc.new_only:
        from training.grow import NewOnly, adapter_masks, union

        if not args.init_from:
            raise ValueError("train.new_only needs --init-from, the model whose weights stay as they are")
        if tc.frozen:
            raise ValueError("train.new_only already keeps every loaded weight fixed; leave train.frozen empty")
        new_only = NewOnly(model, union(grown, adapter_masks(model)))
        trainable = new_only.partial
        groups = new_only.param_groups()
    else:
        trainable = freeze(model, tc.frozen)
        groups = trainable
    ema = copy.deepcopy(model).eval().requires_grad_(False)
    opt = torch.optim.AdamW(groups, lr=tc.lr, weight_decay=tc.weight_decay)
    steps_total = int(args.max_steps or tc.steps)
    warmup = tc.warmup
    batch = tc.batch_size  # the global batch, whatever the number of processes
    ema_decay = tc.ema_decay
    clip = tc.grad_clip
    micro = min(tc.micro_batches, batch)
    if micro % world:
        micro = world * math.ceil(micro / world)  # every rank must run as many micro-batches
    if micro > batch:
        raise ValueError(f"train.batch_size {batch} is too small for {world} processes")
    acp = diffusion.alphas_cumprod()
    # Optional geometric losses on the recovered joints (training/losses.py): weights 0
    # leave the plain feature loss of the reference recipe.
    foot_w = tc.foot_loss
    vel_w = tc.velocity_loss
    mean_t = torch.tensor(data.mean, device=device)
    std_t = torch.tensor(data.std, device=device)

    def lr_at(step):  # linear warmup then cosine decay to 10%
        if step < warmup:
            return (step + 1) / warmup
        p = min(1.0, (step - warmup) / max(1, steps_total - warmup))
        return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * p))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_at)
    args.run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = args.run_dir / "ckpt.pt"
    step = 0
    if ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["opt"])
        sched.load_state_dict(ck["sched"])
        step = ck["step"]
        sampled.update(ck.get("sampled") or {})
        if rank == 0:
            print(f"resumed {ckpt_path} at step {step} (saved by {ck.get('world', 1)} processes)", flush=True)
    elif args.fork_from:
        ck = torch.load(args.fork_from, map_location="cpu", weights_only=False)
        added = _load_fork(model, ema, opt, ck)
        if added and rank == 0:
            print(f"new in this fork (zero at first, fresh optimiser state): {', '.join(added)}", flush=True)
        # opt.load_state_dict brought the old run's lr with it: set this schedule's.
        for g, base in zip(opt.param_groups, sched.base_lrs):
            g["initial_lr"] = base
            g["lr"] = base * lr_at(0)
        sampled.update(ck.get("sampled") or {})
        if rank == 0:
            print(f"forked {args.fork_from} (its step {ck['step']}) into a new schedule at step 0", flush=True)
    elif args.init_from:
        # Sessions lose runs/ but keep the committed model: continue from its (EMA) weights,
        # loaded into the model (and so into its average) above.
        step = 0 if args.restart_schedule else int(init_meta.get("train_steps", 0))
        for _ in range(step):
            sched.step()
        if rank == 0:
            print(f"initialised from {args.init_from} at step {step}", flush=True)

    # Every parameter takes part in every step (the attention layers keep unconditional rows in
    # the graph with zero weight in training, training/model/motionclr.py), so DDP needs no
    # find_unused_parameters.
    train_model = torch.nn.parallel.DistributedDataParallel(model) if distributed else model
    meta = {
        "license": "CC BY-NC 4.0 (weights trained on the Bandai-Namco-Research-Motiondataset, CC BY-NC 4.0)",
        "attribution": "Bandai Namco Research Inc., Bandai-Namco-Research-Motiondataset",
        "model_name": cfg.name or args.model_name,
    }
    if cfg.sampling.guidance is not None:  # what the engine samples this model with by default
        meta["default_guidance"] = cfg.sampling.guidance
    meta.update(args.metadata or {})

    def save():
        if rank != 0:
            return
        tmp = ckpt_path.with_suffix(".tmp")
        torch.save(
            {
                "model": model.state_dict(), "ema": ema.state_dict(), "opt": opt.state_dict(),
                "sched": sched.state_dict(), "step": step, "config": json.loads(mcfg.to_json()),
                "mean": data.mean, "std": data.std, "world": world, "metadata": meta, "train_config": cfg.to_dict(),
                "sampled": dict(sampled),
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
    log = open(args.run_dir / "loss.log", "a") if rank == 0 else None
    multiple = 2**mcfg.levels
    model.train()

    def agree(flag: bool) -> bool:
        """True when any rank says so: all ranks stop (or save) at the same step, or they deadlock."""
        if not distributed:
            return flag
        t = torch.tensor([1.0 if flag else 0.0], device=device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item() > 0)

    last_step = min(steps_total, args.until_step) if args.until_step is not None else steps_total
    first_step = step
    step_seconds = []  # wall time of each step, for the benchmark (training/gpu_run.py)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    while step < last_step:
        step_start = time.perf_counter()
        samples, chunks, indices = global_batch(data, pick, seed, step, batch, micro)
        mine = list(range(rank, len(chunks), world))
        opt.zero_grad(set_to_none=True)
        loss_sum = torch.zeros((), device=device)
        for n, c in enumerate(mine):
            chunk = chunks[c]
            caps, x0, lengths = collate([samples[i] for i in chunk], multiple)
            x0 = x0.to(device)
            tokens = text.lookup(caps).to(device)
            gen = torch.Generator().manual_seed(step_seed(seed, step, 100_000 + c))
            t = torch.randint(0, diffusion.NUM_TRAIN_TIMESTEPS, (x0.shape[0],), generator=gen).to(device)
            noise = torch.randn(x0.shape, generator=gen).to(device)
            xt = diffusion.add_noise(x0, noise, t, acp)
            torch.manual_seed(step_seed(seed, step, 200_000 + c))  # the condition dropout draw
            cond_indices = model.mask_cond_indices(x0.shape[0], device)
            # Gradients are all-reduced once per step, after the last micro-batch (no_sync).
            sync = not distributed or n == len(mine) - 1
            with train_model.no_sync() if not sync else contextlib.nullcontext():
                pred = train_model(xt, t, tokens, cond_indices=cond_indices)
                loss = masked_mse(pred, x0, lengths)
                sources = [indices[i] for i in chunk]  # this micro-batch's dataset indices
                kept = teacher.rows(sources) if teacher is not None else []
                posed = teacher.pose_rows(sources) if teacher is not None else []
                if kept or posed:
                    target = teacher.predict(x0, noise, t, tokens, lengths, cond_indices, acp)
                if kept:
                    per_row = masked_mse_rows(pred[kept], target[kept], lengths[kept])
                    loss = loss + tc.teacher_loss * per_row.sum() / len(chunk)
                if posed:
                    f = list(UPPER_BODY_FEATURES)
                    per_row = masked_mse_rows(pred[posed][..., f], target[posed][..., f], lengths[posed])
                    loss = loss + tc.teacher_loss * per_row.sum() / len(chunk)
                kept2 = second.rows(sources) if second is not None else []
                if kept2:
                    target2 = second.predict(x0, noise, t, tokens, lengths, cond_indices, acp)
                    per_row = masked_mse_rows(pred[kept2], target2[kept2], lengths[kept2])
                    loss = loss + second_weight * per_row.sum() / len(chunk)
                if kept and edit_encoder is not None:
                    loss = loss + tc.teacher_loss * edited_rows_loss(
                        model, teacher, edit_encoder, random.Random(step_seed(seed, step, 300_000 + c)),
                        kept, tc.teacher_edits, caps, x0, noise, xt, t, lengths, acp) / len(chunk)  # fmt: skip
                if foot_w or vel_w:
                    geo = geometric_losses(pred, x0, lengths, mean_t, std_t)
                    loss = loss + foot_w * geo["foot"] + vel_w * geo["velocity"]
                # Weighted by the micro-batch's share of the global batch; DDP averages the
                # ranks' gradients, so each rank's part is scaled by the world size.
                share = len(chunk) / batch
                (loss * share * world).backward()
            loss_sum += loss.detach() * share
        if distributed:
            dist.all_reduce(loss_sum)
        torch.nn.utils.clip_grad_norm_(trainable, clip)
        opt.step()
        sched.step()
        step += 1
        with torch.no_grad():
            # A short warm-up of the average, except in a fine-tune: there the average starts from
            # trained weights (a fork's too), and a warm-up would hand it the first noisy steps.
            d = ema_decay if args.restart_schedule or args.fork_from else min(ema_decay, (1 + step) / (10 + step))
            for pe, pm in zip(ema.parameters(), model.parameters()):
                if pm.requires_grad:  # a kept parameter's average is the parameter itself
                    pe.mul_(d).add_(pm.detach(), alpha=1 - d)
            if new_only is not None:
                new_only.keep_old(ema, model)
        loss_value = float(loss_sum.item())  # waits for the device: the step is done here
        step_seconds.append(time.perf_counter() - step_start)
        if rank == 0:
            bar.update(1)
            postfix = {"loss": f"{loss_value:.4f}", "lr": f"{sched.get_last_lr()[0]:.2e}"}
            # A budget may end the sitting before the bar's ETA (which is the whole schedule's).
            if args.max_minutes:
                postfix["wall_left"] = f"{max(0.0, args.max_minutes - (time.time() - start) / 60):.1f}min"
            if args.max_cpu_minutes:
                cpu_left = args.max_cpu_minutes - (time.process_time() - cpu_start) / 60
                postfix["cpu_left"] = f"{max(0.0, cpu_left):.1f}min"
            bar.set_postfix(postfix, refresh=False)
            log.write(f"{step}\t{loss_value:.5f}\t{time.time() - start:.1f}\n")
            if step % 50 == 0:
                log.flush()
        if agree(rank == 0 and time.time() - last_save > tc.save_minutes * 60):
            save()
            last_save = time.time()
        out_of_time = bool(args.max_minutes and time.time() - start > args.max_minutes * 60)
        out_of_cpu = bool(args.max_cpu_minutes and time.process_time() - cpu_start > args.max_cpu_minutes * 60)
        if (args.max_minutes or args.max_cpu_minutes) and agree(out_of_time or out_of_cpu):
            if rank == 0:
                print(f"\nstopping on the time budget at step {step}", flush=True)
            break
    save()
    bar.close()
    if distributed:
        check_ranks_agree(model, world, rank)
    if log:
        log.close()
    if rank == 0 and args.export:
        from training.model.io import export_model

        export_model(ema.cpu(), args.export, data.mean, data.std, "f16", meta | {"train_steps": step})
        print(f"exported {args.export}")
    if distributed:
        dist.barrier()  # the checkpoint is complete before any rank exits
        dist.destroy_process_group()
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device)
    else:  # the process's peak resident memory (ru_maxrss is in KiB on Linux)
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {
        "device": str(device), "world": world, "rank": rank, "first_step": first_step, "steps": step - first_step,
        "step_seconds": step_seconds, "global_batch": batch, "peak_memory_bytes": int(peak),
        "parameters": sum(p.numel() for p in model.parameters()), "step": step, "steps_total": steps_total,
        "sampled": dict(sampled),
    }  # fmt: skip
