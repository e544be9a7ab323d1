"""Trains the reference MotionCLR (the loop: training/trainer.py; the config: training/config.py).

    python -m training.train --config training/configs/default.json --run-dir runs/default
    torchrun --standalone --nproc_per_node=N -m training.train --config ... --run-dir ...   (several GPUs)

The run resumes from <run dir>/ckpt.pt when it exists. An unknown key in the config is an error
naming it (training/config.py).
"""

from __future__ import annotations

import argparse
import pathlib
import sys


# The trainer's options. None may be a prefix of one of torchrun's (argparse abbreviates, and
# torchrun parses the whole command line: "--run" used to be read as its --run-path); a test checks.
def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=pathlib.Path, required=True)
    parser.add_argument("--run-dir", type=pathlib.Path, required=True, help="run folder (checkpoints, log)")
    parser.add_argument("--max-steps", type=int, default=None, help="override train.steps (the schedule's length)")
    parser.add_argument(
        "--until-step",
        type=int,
        default=None,
        help="stop and save after this step, keeping the schedule of train.steps (for runs in several sittings)",
    )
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
    parser.add_argument(
        "--restart-schedule",
        action="store_true",
        help="with --init-from: run this config's schedule from step 0 (a fine-tune) instead of resuming at the file's train_steps",
    )
    parser.add_argument(
        "--fork-from",
        type=pathlib.Path,
        default=None,
        help="when the run has no checkpoint: start from another run's ckpt.pt (weights, EMA, optimiser) "
        "with this config's schedule and lr from step 0",
    )
    return parser


def options(args: argparse.Namespace):
    """The parsed command line as the trainer's RunOptions."""
    from training.trainer import RunOptions

    return RunOptions(
        run_dir=args.run_dir, max_steps=args.max_steps, until_step=args.until_step, max_minutes=args.max_minutes,
        max_cpu_minutes=args.max_cpu_minutes, threads=args.threads, export=args.export, init_from=args.init_from,
        restart_schedule=args.restart_schedule, fork_from=args.fork_from, model_name=args.config.stem,
    )  # fmt: skip


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    from training.config import ConfigError, load_config
    from training.trainer import train

    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        raise SystemExit(f"error: {e}") from None
    train(cfg, options(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
