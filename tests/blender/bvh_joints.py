"""Joint positions of a BVH file as Blender's own importer (io_anim_bvh) reads them: an independent
reading for the mocap import's test (tests/python/test_import_mocap.py).

    blender -b --factory-startup -noaudio --python tests/blender/bvh_joints.py -- --bvh FILE --out OUT.json \
        [--every 3]

Imports FILE with the importer's defaults (native rotation orders, scale 1, forward -Z, up Y: a Y-up
file comes out Z-up, as a user sees it) and writes, for the source frames 0, every, 2*every, ...,
the world position of every bone's head (the BVH joint) in the file's units: OUT.json with names
[J] (bone names), heads [F][J][3] (Blender's world axes) and frames [F] (source frame numbers).
Standard library only: Blender's Python may not see numpy (a pyenv Python first on PATH becomes
its home).

Blender 3.4's importer opens the file with mode 'rU', which Python 3.11 removed (ValueError:
invalid mode); the module's open() is shimmed to drop the 'U'. Newer importers open with 'r'.
"""

import argparse
import builtins
import json
import sys

import bpy


def shim_open_mode():
    from io_anim_bvh import import_bvh

    def open_without_u(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    import_bvh.open = open_without_u  # a module global shadows the builtin in read_bvh


def main():
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    p = argparse.ArgumentParser(prog="bvh_joints.py")
    p.add_argument("--bvh", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--every", type=int, default=1, help="sample every Nth source frame")
    args = p.parse_args(argv)

    shim_open_mode()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.import_anim.bvh(filepath=args.bvh, global_scale=1.0, frame_start=1, use_fps_scale=False,
                                     update_scene_fps=False, update_scene_duration=True, rotate_mode="NATIVE")  # fmt: skip
    if "FINISHED" not in result:
        raise SystemExit(f"import_anim.bvh failed on {args.bvh}: {result}")
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    action = arm.animation_data.action
    last = int(round(action.frame_range[1]))  # scene frame of the last source frame (source frame 0 -> 1)
    names = [b.name for b in arm.pose.bones]
    frames = list(range(0, last, args.every))
    heads = []
    scene = bpy.context.scene
    for f in frames:
        scene.frame_set(f + 1)
        mw = arm.matrix_world
        heads.append([[round(v, 6) for v in mw @ b.head] for b in arm.pose.bones])
    with open(args.out, "w") as fh:
        json.dump({"names": names, "frames": frames, "heads": heads}, fh)
    print(f"bvh_joints: {len(names)} bones, {len(frames)} frames -> {args.out}")


if __name__ == "__main__":  # run with --python; the tests import shim_open_mode
    main()
