"""Mutation fuzzer for the BVH reader of the mocap import (training/data/bvh.py).

    python native/fuzz/fuzz_bvh.py --seconds 20 [--corpus native/fuzz/corpus/bvh] [--out build/fuzz/bvh]

The reader is Python, so libFuzzer does not apply; this drives it the same way: start from the
seed files, mutate them (truncate, flip bytes, drop, duplicate or swap lines, replace numbers with
huge, negative, NaN or garbage tokens, nest braces, splice two seeds), parse every mutant and run
forward kinematics on what parses. The only acceptable failure is BvhError (a ValueError naming
the file and line). Anything else (IndexError, RecursionError, MemoryError, a hang past the
per-input time limit) is saved under --out and makes the run fail, with the traceback.
Deterministic for a given --seed.
"""

from __future__ import annotations

import argparse
import pathlib
import random
import sys
import tempfile
import time
import traceback

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from training.data.bvh import BvhError, parse_bvh, world_positions  # noqa: E402

TOKENS = ["nan", "inf", "-inf", "1e309", "-0", "999999999", "0x10", "", "{", "}", "ROOT", "JOINT", "End",
          "Site", "CHANNELS", "OFFSET", "MOTION", "Frames:", "Frame", "Time:", "-1", "6", "3", "abc"]  # fmt: skip


def mutate(data: str, other: str, rng: random.Random) -> str:
    lines = data.split("\n")
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(8)
        if op == 0 and data:  # truncate
            return data[: rng.randrange(len(data))]
        if op == 1 and lines:  # drop a line
            del lines[rng.randrange(len(lines))]
        elif op == 2 and lines:  # duplicate a line (repeatedly: deep nesting, many joints)
            i = rng.randrange(len(lines))
            lines[i:i] = [lines[i]] * rng.choice([1, 2, 50, 2000])
        elif op == 3 and len(lines) > 1:  # swap two lines
            i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == 4 and lines:  # replace a token
            i = rng.randrange(len(lines))
            parts = lines[i].split()
            if parts:
                parts[rng.randrange(len(parts))] = rng.choice(TOKENS)
                lines[i] = " ".join(parts)
        elif op == 5 and lines:  # flip a byte
            i = rng.randrange(len(lines))
            if lines[i]:
                k = rng.randrange(len(lines[i]))
                lines[i] = lines[i][:k] + chr(rng.randrange(1, 256)) + lines[i][k + 1 :]
        elif op == 6:  # splice another seed in
            o = other.split("\n")
            a = rng.randrange(len(lines) + 1)
            lines[a:a] = o[rng.randrange(len(o)) :]
        else:  # deep nesting
            i = rng.randrange(len(lines) + 1)
            lines[i:i] = ["JOINT j", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"] * rng.choice(
                [1, 70, 500]
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--corpus", type=pathlib.Path, default=REPO / "native" / "fuzz" / "corpus" / "bvh")
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "build" / "fuzz" / "bvh")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--input-seconds", type=float, default=5.0, help="a slower input counts as a hang")
    args = parser.parse_args(argv)
    seeds = [p.read_text(encoding="latin-1") for p in sorted(args.corpus.glob("*.bvh"))]
    if not seeds:
        raise SystemExit(f"no seed files in {args.corpus}")
    rng = random.Random(args.seed)
    start, runs, rejected = time.time(), 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "input.bvh"
        while time.time() - start < args.seconds:
            data = mutate(rng.choice(seeds), rng.choice(seeds), rng)
            path.write_bytes(data.encode("latin-1", errors="replace"))
            t0 = time.time()
            try:
                motion = parse_bvh(path)
                world_positions(motion)
            except BvhError as exc:
                rejected += 1
                if str(path) not in str(exc):
                    return _crash(args.out, data, f"BvhError without the file name: {exc}")
            except Exception:  # noqa: BLE001 - any other exception is the bug this looks for
                return _crash(args.out, data, traceback.format_exc())
            if time.time() - t0 > args.input_seconds:
                return _crash(args.out, data, f"input took {time.time() - t0:.1f} s")
            runs += 1
    print(f"fuzz_bvh: {runs} inputs in {args.seconds:.0f} s, {rejected} rejected with BvhError, no other failure")
    return 0


def _crash(out: pathlib.Path, data: str, why: str) -> int:
    out.mkdir(parents=True, exist_ok=True)
    n = len(list(out.glob("crash-*.bvh")))
    path = out / f"crash-{n}.bvh"
    path.write_bytes(data.encode("latin-1", errors="replace"))
    print(f"fuzz_bvh: failure (input saved to {path}):\n{why}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
