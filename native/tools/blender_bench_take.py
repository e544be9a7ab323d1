"""Times one take from Generate to keys on the rig, stage by stage, inside Blender (docs/benchmarks.md).

    blender -b --factory-startup -noaudio --python native/tools/blender_bench_take.py -- [--frames 196 --runs 3 --threads 2]

Stages: engine (engine.generate, 10 DPM-Solver++ steps, guidance 2.5), retarget and keyframe (as
timed by retarget_apply.build_action), assign (the rest of writing the take: action assignment,
the take record with its joints). The demo character (Mixamo names) is the target. The first run
also loads the model; it is reported apart and left out of the medians.
"""

import argparse
import os
import statistics
import sys
import time

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import blender_loader  # noqa: E402


def main(argv):
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=int, default=196)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    addon = blender_loader.addon()
    addon.register()
    api = sys.modules["motionclr_addon.api"]
    engine_host = sys.modules["motionclr_addon.engine_host"]
    rig = blender_loader.demo_rig()
    arm = rig.build_armature("DemoCharacter")
    t0 = time.perf_counter()
    engine_host.engine_for(sys.modules["motionclr_addon.prefs"].resolved_model_path())
    load_s = time.perf_counter() - t0
    rows = []
    for i in range(args.runs):
        t0 = time.perf_counter()
        request = api.new_request("a person walks forward, then waves the right hand.", args.frames / 20.0,
                                  seed=i + 1, steps=10)  # fmt: skip
        pending = api.prepare(bpy.context, request, arm=arm, threads=args.threads)
        prep = time.perf_counter() - t0
        pending.job.run()
        pending.finish(bpy.context)
        total = time.perf_counter() - t0
        t = dict(pending.timings, prepare=prep, total=total)
        rows.append(t)
        print(f"run {i + 1}: " + ", ".join(f"{k} {v:.3f} s" for k, v in t.items()), flush=True)
    print(f"model load {load_s:.3f} s")
    print(f"| stage | median of {len(rows)} runs (s) |")
    print("|---|---|")
    for k in ("prepare", "engine", "retarget", "keyframe", "assign", "total"):
        print(f"| {k} | {statistics.median(r[k] for r in rows):.3f} |")


main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
