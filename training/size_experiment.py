"""Model-size experiment: train a few widths of the default recipe on the same compute, compare.

    python -m training.size_experiment --base-dims 32,64,96 --cpu-minutes 12 --out runs/size

Each width is the default config (training/configs/default.json) with another `base_dim`, trained
from scratch on one thread for the same process CPU time (a budget a busy machine does not skew,
unlike wall time), exported, and evaluated on the same seeded validation subset with the
evaluator. Finished widths are skipped on a rerun, so the experiment survives interruptions.
Prints a markdown table and writes OUT/results.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
METRICS = ("r_precision_top3", "fid", "diversity", "mm_distance", "foot_skate", "jitter")


def run_width(base_dim: int, args) -> dict:
    from training import evaluate, train

    folder = args.out / f"c{base_dim}"
    result_file = folder / "result.json"
    if result_file.exists():
        return json.loads(result_file.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    cfg = json.loads(args.config.read_text())
    cfg["name"] = f"size-c{base_dim}"
    cfg["model"]["base_dim"] = base_dim
    config = folder / "config.json"
    config.write_text(json.dumps(cfg, indent=2))
    model = folder / "model.safetensors"
    if not model.exists():
        train.main(["--config", str(config), "--run-dir", str(folder), "--threads", "1",
                    "--max-cpu-minutes", str(args.cpu_minutes), "--export", str(model)])  # fmt: skip
    steps = len((folder / "loss.log").read_text().splitlines())
    from training.model.io import load_exported

    net, _, _, _ = load_exported(model)
    params = sum(p.numel() for p in net.parameters())
    metrics = evaluate.run(
        evaluate.build_parser().parse_args(
            ["--model", str(model), "--max-clips", str(args.max_clips), "--threads", "1", "--mm-captions", "0"]
        )
    )
    out = {"base_dim": base_dim, "params": params, "steps": steps, "cpu_minutes": args.cpu_minutes, **metrics}
    result_file.write_text(json.dumps(out, indent=1))
    return out


def table(results: list) -> str:
    head = "| base_dim | parameters | steps | " + " | ".join(METRICS) + " |"
    rows = [head, "|" + "---|" * (3 + len(METRICS))]
    if results:
        real = results[0]["real"]
        rows.append("| real motions | | | " + " | ".join(f"{real[m]:.3f}" for m in METRICS) + " |")
    for r in results:
        g = r["generated"]
        rows.append(
            f"| {r['base_dim']} | {r['params'] / 1e6:.1f} M | {r['steps']} | "
            + " | ".join(f"{g[m]:.3f}" for m in METRICS)
            + " |"
        )
    return "\n".join(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base-dims", default="32,64,96")
    parser.add_argument("--cpu-minutes", type=float, default=12.0)
    parser.add_argument("--max-clips", type=int, default=64)
    parser.add_argument("--config", type=pathlib.Path, default=REPO / "training" / "configs" / "default.json")
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "runs" / "size")
    args = parser.parse_args(argv)
    results = []
    for d in [int(x) for x in args.base_dims.split(",")]:
        results.append(run_width(d, args))
        print(table(results), flush=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
