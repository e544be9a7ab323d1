"""Trains the text-motion evaluator on the training split of our dataset (CPU, a few minutes).

    python -m training.eval.train_evaluator [--data .cache/dataset/bn-v1-...] [--out models/evaluator.safetensors]
                                            [--steps 600] [--minutes 30] [--threads 1]

Each step takes `batch` distinct training motions, one random caption each and a random crop
at the clip's evaluation length (length capped at 196, rounded down to a multiple of 4), and
minimises the symmetric InfoNCE loss over the batch with a learned temperature. Motions whose
content+style label equals the positive's are removed from its negatives: their captions come
from the same phrase pool, so treating them as wrong answers would teach the model to split
hairs that the text cannot express.

Ends with a validation report (R-precision with true and with shuffled captions, real-vs-real
FID between two halves, MM-distance, diversity) that is also stored in the file's metadata.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import random
import sys
import time

import numpy as np
import torch
from torch.nn import functional as F

from training.eval import metrics
from training.eval.clips import cache_clips, label_report
from training.eval.model import DEFAULT_PATH, Evaluator, EvaluatorConfig, eval_length, save_evaluator


def default_data_root() -> pathlib.Path:
    from training.data.build_dataset import build, default_source

    return build(default_source(), pathlib.Path(".cache/dataset"))


class TokenBank:
    """Frozen MiniLM features of a caption list (the trainer's on-disk cache) and their masks."""

    def __init__(self, captions: list, cache_dir: pathlib.Path = pathlib.Path(".cache/text")):
        from training.model.text_encoders import MINILM_MAX_TOKENS, load_reference_tokenizer
        from training.train import CaptionFeatures

        self.features = CaptionFeatures(captions, "minilm", MINILM_MAX_TOKENS, cache_dir)
        ids = load_reference_tokenizer()(list(captions), truncation=True, max_length=MINILM_MAX_TOKENS)["input_ids"]
        self.lengths = {c: len(i) for c, i in zip(captions, ids)}

    def lookup(self, captions: list) -> tuple[torch.Tensor, torch.Tensor]:
        tokens = self.features.lookup(captions)
        lengths = torch.tensor([self.lengths[c] for c in captions])
        mask = torch.arange(tokens.shape[1])[None] < lengths[:, None]
        return tokens, mask


def load_train_items(root: pathlib.Path) -> tuple[list, np.ndarray, np.ndarray]:
    items = json.loads((root / "index.json").read_text())["items"]
    features = np.load(root / "features.npy", mmap_mode="r")
    train = []
    for it in items:
        if it["split"] == "train" and it["length"] >= 40:
            train.append(
                (features[it["start"] : it["start"] + it["length"]], it["captions"], f"{it['content']}|{it['style']}")
            )
    return train, np.load(root / "mean.npy"), np.load(root / "std.npy")


def make_batch(model: Evaluator, train: list, rng: random.Random, size: int):
    chosen = rng.sample(range(len(train)), size)
    caps, labels, clips = [], [], []
    for i in chosen:
        feats, captions, label = train[i]
        n = eval_length(len(feats), model.cfg)
        start = rng.randint(0, len(feats) - n)
        clips.append(model.normalise(feats[start : start + n]))
        caps.append(rng.choice(captions))
        labels.append(label)
    lengths = torch.tensor([len(c) for c in clips])
    x = torch.zeros(size, int(lengths.max()), model.cfg.motion_feats)
    for r, c in enumerate(clips):
        x[r, : len(c)] = torch.from_numpy(c)
    same = torch.tensor([[a == b for b in labels] for a in labels])
    return caps, x, lengths, same


def encode_motion_chunks(model: Evaluator, x: torch.Tensor, lengths: torch.Tensor, chunks: int = 4) -> torch.Tensor:
    """The motion encoder over length-sorted sub-batches, each padded only to its own longest clip.

    Exact (the encoder ignores padding) and about a third cheaper than padding every clip to the
    batch's longest one; the order of the result is the input's.
    """
    order = torch.argsort(lengths)
    out = torch.empty(len(x), model.cfg.embed_dim)
    parts = []
    for idx in torch.tensor_split(order, chunks):
        if len(idx):
            n = int(lengths[idx].max())
            parts.append((idx, model.motion(x[idx, :n], lengths[idx])))
    return out.index_put((torch.cat([i for i, _ in parts]),), torch.cat([e for _, e in parts]))


def contrastive_loss(text: torch.Tensor, motion: torch.Tensor, same: torch.Tensor, scale: torch.Tensor):
    logits = scale * text @ motion.T
    # Same-label pairs off the diagonal are neither positives nor negatives.
    logits = logits.masked_fill(same & ~torch.eye(len(same), dtype=torch.bool), float("-inf"))
    target = torch.arange(len(text))
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))


def validation_report(model: Evaluator, val: list, bank: TokenBank, seed: int = 0) -> dict:
    text = model.embed_token_features(*bank.lookup([c.caption for c in val]))
    motion = model.embed_motions([c.features for c in val])
    rp = metrics.r_precision(text, motion, repeats=20, seed=seed)
    shuffled = metrics.r_precision(text[np.random.default_rng(seed + 1).permutation(len(text))], motion, repeats=20)
    half = np.random.default_rng(seed + 2).permutation(len(motion))
    return {
        "r_precision": [round(float(v), 4) for v in rp],
        "r_precision_shuffled": [round(float(v), 4) for v in shuffled],
        "fid_real_halves": round(metrics.fid(motion[half[: len(half) // 2]], motion[half[len(half) // 2 :]]), 4),
        "mm_distance": round(metrics.matching_distance(text, motion), 4),
        "diversity": round(metrics.diversity(motion, seed=seed), 4),
        "labels": label_report(val),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--data", type=pathlib.Path, default=None, help="built dataset folder (default: build/locate the cache)"
    )
    parser.add_argument("--out", type=pathlib.Path, default=DEFAULT_PATH)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--minutes", type=float, default=30.0, help="stop early after this wall time")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = random.Random(args.seed)
    root = pathlib.Path(args.data) if args.data else default_data_root()
    train, mean, std = load_train_items(root)
    val = cache_clips(root, "val", seed=args.seed)
    train_caps = sorted({c for _, caps, _ in train for c in caps})
    print(f"{len(train)} training motions, {len(train_caps)} captions; {len(val)} validation clips", flush=True)
    bank = TokenBank(train_caps)
    val_bank = TokenBank(sorted({c.caption for c in val}))

    cfg = EvaluatorConfig()
    model = Evaluator(cfg, mean, std)
    n_params = sum(p.numel() for p in model.parameters())
    print(f"evaluator: {n_params / 1e6:.2f} M parameters", flush=True)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=0.01)
    warmup = min(200, args.steps // 10)

    def lr_at(step):  # warmup, then cosine to 5%
        if step < warmup:
            return (step + 1) / warmup
        p = (step - warmup) / max(1, args.steps - warmup)
        return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, p)))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_at)
    start = time.time()
    step, running = 0, 0.0
    history = []
    while step < args.steps:
        model.train()
        caps, x, lengths, same = make_batch(model, train, rng, args.batch)
        tokens, mask = bank.lookup(caps)
        loss = contrastive_loss(
            model.text(tokens, mask), encode_motion_chunks(model, x, lengths), same, model.logit_scale.exp()
        )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        with torch.no_grad():
            model.logit_scale.clamp_(0.0, math.log(100.0))  # temperature no lower than 0.01
        step += 1
        running = 0.98 * running + 0.02 * loss.item() if step > 1 else loss.item()
        timed_out = time.time() - start > args.minutes * 60
        if step % args.eval_every == 0 or step == args.steps or timed_out:
            rp = validation_report(model, val, val_bank)["r_precision"]
            history.append({"step": step, "loss": round(running, 4), "val_r_precision": rp})
            print(f"step {step} loss {running:.4f} temp {1 / model.logit_scale.exp().item():.3f} "
                  f"val R@1/2/3 {rp} ({time.time() - start:.0f} s)", flush=True)  # fmt: skip
        if timed_out:
            print(f"stopping after {args.minutes} minutes at step {step}", flush=True)
            break
    report = validation_report(model, val, val_bank)
    notes = {"steps": step, "seconds": round(time.time() - start), "batch": args.batch, "lr": args.lr,
             "seed": args.seed, "data": root.name, "train_motions": len(train), "history": history,
             "validation": report}  # fmt: skip
    save_evaluator(model, args.out, notes)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
