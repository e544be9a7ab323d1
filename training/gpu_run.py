"""A prepared GPU run: a few hundred training steps, timed, then an exported model.

On this machine (it has the motion capture and the text encoder):

    python -m training.gpu_run pack --out .gpu/bn-pack.npz

On the GPU machine (it gets the working tree and the git-ignored .gpu/ folder, carried):

    python -m training.gpu_run run --pack .gpu/bn-pack.npz --work /tmp/gpu --steps 300 --out OUT

`run` unpacks the text encoder, builds the dataset from the pack's joints (the same build as
training.data.build_dataset, about three minutes of one core), then trains the config (default:
training/configs/default.json) for --steps steps from scratch: in this process on one GPU (or
the CPU), under torchrun with one process per GPU when there are several (or --procs N; on CPU
the processes talk through gloo). It prints and writes report.json: the step time (median after
the warm-up steps), samples per second (global batch / step time), peak memory per process
(CUDA's max allocated, or the CPU process's peak resident size) and the exported model's path.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

WARMUP_STEPS = 10  # the first steps pay for CUDA's start, the allocator and kernel selection


def cmd_pack(args) -> int:
    from training.data.build_dataset import default_source
    from training.data.pack import pack

    summary = pack(args.source or default_source(), args.out, args.work)
    print(json.dumps(summary))
    print(f"wrote {args.out}: {summary['bytes'] / 2**20:.1f} MiB")
    return 0


def prepare(args) -> pathlib.Path:
    """Unpacks the encoder, builds the dataset, writes the run's config; returns the config path."""
    from training.config import load_config
    from training.data.build_dataset import build
    from training.data.pack import check_captions, kept_token_ids, unpack_encoder

    work = args.work
    encoder = unpack_encoder(args.pack, work / "minilm")
    os.environ["MOTIONCLR_MINILM_DIR"] = str(encoder)  # the build, the trainer and torchrun's workers
    start = time.time()
    root = build(args.pack, work / "dataset", n_compositions=args.compositions, n_stops=args.stops)
    print(f"dataset ready in {time.time() - start:.0f} s: {root}", flush=True)
    from training.data.datasets import BandaiDataset
    from training.model.text_encoders import load_reference_tokenizer

    check_captions(
        BandaiDataset(root, "train").captions(), load_reference_tokenizer(encoder), kept_token_ids(args.pack)
    )
    cfg = load_config(args.config)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, root=str(root)))
    if args.batch_size:
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, batch_size=args.batch_size))
    path = work / "config.json"
    path.write_text(json.dumps(cfg.to_dict(), indent=1))
    return path


def worker_argv(args, config: pathlib.Path) -> list:
    argv = ["--config", str(config), "--run-dir", str(args.work / "run"), "--steps", str(args.steps)]
    return argv + (["--threads", str(args.threads)] if args.threads else [])


def cmd_worker(args) -> int:
    """One training process (the only one, or one of torchrun's): trains, writes its numbers."""
    import torch

    from training.config import load_config
    from training.trainer import RunOptions, train

    rank = int(os.environ.get("RANK", 0))
    opts = RunOptions(
        run_dir=args.run_dir, max_steps=args.steps, threads=args.threads, model_name="gpu-run",
        export=args.run_dir / "model.safetensors",
    )  # fmt: skip
    stats = train(load_config(args.config), opts)
    stats["torch"] = torch.__version__
    if torch.cuda.is_available():
        stats["gpu"] = torch.cuda.get_device_name(0)
    (args.run_dir / f"stats-rank{rank}.json").write_text(json.dumps(stats))
    return 0


def summarise(run_dir: pathlib.Path, world: int) -> dict:
    ranks = [json.loads((run_dir / f"stats-rank{r}.json").read_text()) for r in range(world)]
    first = ranks[0]
    times = first["step_seconds"]
    timed = times[WARMUP_STEPS:] if len(times) > 2 * WARMUP_STEPS else times[len(times) // 2 :]
    step = statistics.median(timed)
    return {
        "device": first["device"], "gpu": first.get("gpu"), "torch": first["torch"], "processes": world,
        "parameters": first["parameters"], "steps": first["steps"], "global_batch": first["global_batch"],
        "step_seconds_median": round(step, 5), "step_seconds_first": round(times[0], 3),
        "timed_steps": len(timed), "samples_per_second": round(first["global_batch"] / step, 1),
        "peak_memory_mib": [round(r["peak_memory_bytes"] / 2**20, 1) for r in ranks],
        "wall_seconds": round(sum(times), 1), "model": str(run_dir / "model.safetensors"),
    }  # fmt: skip


def cmd_run(args) -> int:
    import torch

    args.work.mkdir(parents=True, exist_ok=True)
    config = prepare(args)
    procs = args.procs or max(1, torch.cuda.device_count())
    run_dir = args.work / "run"
    if run_dir.exists():  # a benchmark starts from scratch, never from an old checkpoint
        import shutil

        shutil.rmtree(run_dir)
    if procs == 1:
        cmd_worker(argparse.Namespace(config=config, run_dir=run_dir, steps=args.steps, threads=args.threads))
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={procs}",
               "-m", "training.gpu_run", "worker", *worker_argv(args, config)]  # fmt: skip
        repo = str(pathlib.Path(__file__).resolve().parents[1])  # the workers import training from here
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [repo, os.environ.get("PYTHONPATH")])))
        if args.threads:
            env["OMP_NUM_THREADS"] = str(args.threads)
        subprocess.run(cmd, env=env, check=True)
    report = summarise(run_dir, procs)
    print(json.dumps(report, indent=1))
    for folder in [args.work] + ([args.out] if args.out else []):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "report.json").write_text(json.dumps(report, indent=1))
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pack", help="write the compact data file (here, where the motion capture is)")
    p.add_argument("--source", type=pathlib.Path, default=None, help="archive or extracted folder (default: ../shared)")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path(".gpu/bn-pack.npz"))
    p.add_argument(
        "--work", type=pathlib.Path, default=pathlib.Path(".cache/dataset"), help="where a tarball is extracted"
    )
    r = sub.add_parser("run", help="build the data from the pack, train, time, export (on the GPU machine)")
    r.add_argument("--pack", type=pathlib.Path, default=pathlib.Path(".gpu/bn-pack.npz"))
    r.add_argument("--work", type=pathlib.Path, default=pathlib.Path("/tmp/motionclr-gpu"))
    r.add_argument("--config", type=pathlib.Path, default=pathlib.Path("training/configs/default.json"))
    r.add_argument("--steps", type=int, default=300)
    r.add_argument("--batch-size", type=int, default=None, help="override train.batch_size (the global batch)")
    r.add_argument("--procs", type=int, default=None, help="processes (default: one per GPU, or 1 without GPUs)")
    r.add_argument("--threads", type=int, default=None, help="torch threads per process")
    r.add_argument("--compositions", type=int, default=3000, help="as training.data.build_dataset")
    r.add_argument("--stops", type=int, default=900, help="as training.data.build_dataset")
    r.add_argument("--out", type=pathlib.Path, default=None, help="also write report.json here (e.g. $OUT)")
    w = sub.add_parser("worker", help="internal: one training process of `run`")
    w.add_argument("--config", type=pathlib.Path, required=True)
    w.add_argument("--run-dir", type=pathlib.Path, required=True)
    w.add_argument("--steps", type=int, required=True)
    w.add_argument("--threads", type=int, default=None)
    return parser


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    return {"pack": cmd_pack, "run": cmd_run, "worker": cmd_worker}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
