"""The rule for replacing the default model (the language issue's item 6), in one command.

    PYTHONPATH=build/python python -m training.eval.gates --model M [--threads 2] [--json out.json]

Runs on M, in this order, and prints every bar with its measured value:
- the language probe (training/eval/probe.py, seeds 1-3): overall >= 0.9 and every content
  >= 2/3;
- the evaluator on two validation subsets (128 clips with seed 0, 256 clips with seed 1; the
  metrics of docs/evaluation.md): R-precision top-3 >= 0.8x real, diversity within 15 % of real,
  foot skate <= 1.5x real, on both;
- the edit-effect tests (tests/python/test_edit_effects.py with MOTIONCLR_EFFECTS_MODEL=M): pass.

The last line is one JSON object; the exit status is 0 only when every bar holds. --skip names
stages to leave out (probe, eval128, eval256, effects) for a quicker look; a skipped stage counts
as not passed. The guidance is the file's own default_guidance throughout.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[2]
SUBSETS = {"eval128": (128, 0), "eval256": (256, 1)}  # name: (clips, seed)
BARS = {"probe_overall": 0.9, "probe_min_content": 2 / 3, "r3_ratio": 0.8, "diversity_gap": 0.15, "skate_ratio": 1.5}


def probe_stage(model: pathlib.Path, threads: int) -> list:
    from training.eval import probe

    summary = probe.run_probe(model, threads)
    worst = min(summary["per_content"], key=summary["per_content"].get)
    return [
        ("probe overall", summary["overall"], f">= {BARS['probe_overall']}", summary["overall"] >= BARS["probe_overall"]),
        (f"probe lowest content ({worst})", summary["min_content"], ">= 2/3",
         summary["min_content"] >= BARS["probe_min_content"] - 1e-9),
    ]  # fmt: skip


def evaluator_stage(model: pathlib.Path, threads: int, clips: int, seed: int, dataset) -> list:
    from training import evaluate

    argv = ["--model", str(model), "--max-clips", str(clips), "--seed", str(seed), "--threads", str(threads)]
    if dataset is not None:
        argv += ["--dataset", str(dataset)]
    result = evaluate.run(evaluate.build_parser().parse_args(argv))
    real, gen = result["real"], result["generated"]
    r3 = gen["r_precision_top3"] / real["r_precision_top3"]
    gap = abs(gen["diversity"] - real["diversity"]) / real["diversity"]
    skate = gen["foot_skate"] / real["foot_skate"]
    tag = f"{clips} clips, seed {seed}"
    return [
        (f"R@3 vs real ({tag})", r3, f">= {BARS['r3_ratio']}x", r3 >= BARS["r3_ratio"]),
        (f"diversity gap ({tag})", gap, f"<= {BARS['diversity_gap']:.0%}", gap <= BARS["diversity_gap"]),
        (f"foot skate vs real ({tag})", skate, f"<= {BARS['skate_ratio']}x", skate <= BARS["skate_ratio"]),
    ]


def effects_stage(model: pathlib.Path) -> list:
    env = dict(os.environ, MOTIONCLR_EFFECTS_MODEL=str(model.resolve()))
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/python/test_edit_effects.py"]
    r = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    failed = [line.split("::")[-1] for line in r.stdout.splitlines() if line.startswith("FAILED")]
    summary = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr.strip()[-200:]
    rows = [("edit-effect tests", summary, "all pass", r.returncode == 0)]
    rows += [(f"  failed: {name}", "", "", False) for name in failed]
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=pathlib.Path, required=True)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dataset", type=pathlib.Path, default=None, help="built dataset folder for the evaluator")
    parser.add_argument("--skip", default="", help="comma-separated stages to leave out: probe,eval128,eval256,effects")
    parser.add_argument("--json", type=pathlib.Path, help="also write the rows here")
    args = parser.parse_args(argv)
    if not args.model.is_file():
        parser.error(f"{args.model} is not a file")
    skip = {s for s in args.skip.split(",") if s}
    unknown = skip - {"probe", *SUBSETS, "effects"}
    if unknown:
        parser.error(f"unknown stages in --skip: {sorted(unknown)}")
    rows = []
    if "probe" not in skip:
        rows += probe_stage(args.model, args.threads)
    for name, (clips, seed) in SUBSETS.items():
        if name not in skip:
            rows += evaluator_stage(args.model, args.threads, clips, seed, args.dataset)
    if "effects" not in skip:
        rows += effects_stage(args.model)
    for label, value, bar, ok in rows:
        shown = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"{'PASS' if ok else 'FAIL' if bar else '    '}  {label:48s} {shown:>30s}  {bar}")
    passed = bool(rows) and not skip and all(ok for _, _, bar, ok in rows if bar)
    print("every bar holds: the file may replace the default" if passed else "not every bar holds (or stages skipped)")
    out = {"model": str(args.model), "passed": passed, "skipped": sorted(skip),
           "rows": [{"gate": label, "value": value, "bar": bar, "pass": ok} for label, value, bar, ok in rows]}  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    print(json.dumps(out))
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
