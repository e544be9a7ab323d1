"""The evaluation of a text-to-motion model (docs/evaluation.md): clips, real embeddings, generated
motions, every metric. The command is training/evaluate.py, whose options are `args` here.
"""

from __future__ import annotations

import json
import pathlib
import random
import sys
import time

import numpy as np

from training.data.skeleton import features_to_joints
from training.eval import metrics
from training.eval.clips import cache_clips, folder_clips, label_report, subset
from training.eval.model import load_evaluator


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def summarise(text, motion, joints, reference, mm_groups, args, fid_value=None) -> dict:
    """Every metric for one motion set; `reference` is the real embedding set FID compares with."""
    rp = metrics.r_precision(text, motion, args.batch, 3, args.rp_repeats, args.seed)
    out = {
        "r_precision_top1": rp[0],
        "r_precision_top2": rp[1],
        "r_precision_top3": rp[2],
        "fid": fid_value if fid_value is not None else metrics.fid(motion, reference),
        "diversity": metrics.diversity(motion, args.diversity_pairs, args.seed),
        "multimodality": metrics.multimodality(mm_groups),
        "mm_distance": metrics.matching_distance(text, motion),
        "foot_skate": metrics.foot_skate(joints),
        "floor_penetration": metrics.floor_penetration(joints),
        "jitter": metrics.jitter(joints),
        "count": len(motion),
    }
    return {k: (v if isinstance(v, int) else round(float(v), 4)) for k, v in out.items()}


def load_clips(args) -> list:
    if args.data:
        log(f"building clips from {args.data} ...")
        return folder_clips(args.data, args.max_clips, args.seed)
    root = args.dataset
    if root is None:
        from training.data.build_dataset import build, default_source

        root = build(default_source(), pathlib.Path(".cache/dataset"))
    return subset(cache_clips(pathlib.Path(root), "val", seed=args.seed), args.max_clips, args.seed)


def real_mm_groups(clips: list, embeddings: np.ndarray, args) -> list:
    """Real analogue of multimodality: embeddings of real clips sharing a label (several takes of
    one described action), up to mm_captions labels and mm_repeats clips per label."""
    groups = {}
    for i, c in enumerate(clips):
        groups.setdefault(c.label, []).append(i)
    labels = sorted(k for k, v in groups.items() if len(v) >= 2)
    random.Random(args.seed).shuffle(labels)
    return [embeddings[groups[k][: args.mm_repeats]] for k in labels[: args.mm_captions]]


def run(args) -> dict:
    import torch

    torch.set_num_threads(args.threads)
    start = time.time()
    evaluator, _ = load_evaluator(args.evaluator)
    clips = load_clips(args)
    if len(clips) < 2:
        raise SystemExit(f"only {len(clips)} usable clips; need at least 2")
    info = label_report(clips, args.batch)
    log(f"{len(clips)} clips: {json.dumps(info)}")

    from training.model.text_encoders import MiniLMEncoder

    encoder = MiniLMEncoder(max_tokens=evaluator.cfg.max_tokens)
    text = evaluator.embed_texts([c.caption for c in clips], encoder)
    real = evaluator.embed_motions([c.features for c in clips])
    real_joints = [features_to_joints(c.features) for c in clips]
    half = np.random.default_rng(args.seed).permutation(len(real))
    fid_halves = metrics.fid(real[half[: len(half) // 2]], real[half[len(half) // 2 :]])
    result = {"real": summarise(text, real, real_joints, real, real_mm_groups(clips, real, args), args, fid_halves)}
    log(f"real: {json.dumps(result['real'])}")
    backend = None
    if not args.real_only:
        backend = generated_metrics(args, clips, text, real, evaluator, result, start)
    if args.out:
        details = {**result, "labels": info, "backend": backend, "seconds": round(time.time() - start),
                   "settings": {k: str(v) for k, v in vars(args).items()}}  # fmt: skip
        pathlib.Path(args.out).write_text(json.dumps(details, indent=1))
    return result


def generated_metrics(args, clips, text, real, evaluator, result, start) -> str:
    """Generates the motions, adds result["generated"]; returns the backend's name."""

    from training.eval.generation import generate_grouped, make_generator

    gen = make_generator(args.model, args.backend, args.threads, args.steps, args.sampler, args.guidance)
    log(f"generating {len(clips)} motions + {args.mm_captions} x {args.mm_repeats} with the {gen.name} backend ...")
    lengths = [len(c.features) for c in clips]
    if max(lengths) > gen.max_frames:
        raise SystemExit(f"the model generates at most {gen.max_frames} frames; clips are up to {max(lengths)}")

    def progress(done, total):
        log(f"  {done}/{total} ({time.time() - start:.0f} s)")

    feats = generate_grouped(gen, [c.caption for c in clips], lengths, args.seed, args.rows_per_call, progress)
    motion = evaluator.embed_motions(feats)
    joints = [features_to_joints(f) for f in feats]
    mm_groups = []
    if args.mm_captions > 0 and args.mm_repeats > 1:
        picks = sorted(random.Random(args.seed + 1).sample(range(len(clips)), min(args.mm_captions, len(clips))))
        prompts = [clips[i].caption for i in picks for _ in range(args.mm_repeats)]
        mm_lengths = [lengths[i] for i in picks for _ in range(args.mm_repeats)]
        # A seed range of its own so these rows are not copies of the main generation's.
        mm_feats = generate_grouped(gen, prompts, mm_lengths, args.seed + 100_000, args.rows_per_call, progress)
        mm_emb = evaluator.embed_motions(mm_feats)
        mm_groups = [mm_emb[k * args.mm_repeats : (k + 1) * args.mm_repeats] for k in range(len(picks))]
    result["generated"] = summarise(text, motion, joints, real, mm_groups, args)
    log(f"generated: {json.dumps(result['generated'])} ({time.time() - start:.0f} s)")
    return gen.name
