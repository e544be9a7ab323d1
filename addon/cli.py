"""Headless MotionCLR: generate a take onto an armature of a .blend and save the result.

    blender -b FILE.blend --python-exit-code 1 --python addon/cli.py -- \
        --prompt "a person waves" --armature Armature --out OUT.blend \
        [--seconds 6 --seed 1 --steps 10 --sampler dpmpp --guidance G --edits plan.json \
         --rig-map map.json --model M.safetensors --bvh OUT.bvh]
    python addon/cli.py -- --blend FILE.blend ...     (Blender as a Python module, PyPI's bpy)

Writes OUT.blend (the take as a new action, assigned to the armature; its previous action kept)
and OUT.npy (the engine's joints [T, 22, 3] for that take; an existing one is replaced, with a
note). Every output path is checked before generating. Exits 2 with one clear line on bad input,
1 on other failures. Files are replaced atomically: a failed write keeps the previous take. Works from a source checkout (the add-on package is the folder this
file is in; the engine comes from the build via native.py) and from an installed add-on.
"""

import argparse
import importlib
import importlib.util
import json
import math
import os
import sys

import bpy

HERE = os.path.dirname(os.path.realpath(__file__))


def _fail(message, code=2):
    print(f"motionclr cli: error: {message}", file=sys.stderr, flush=True)
    sys.exit(code)


def _addon_package():
    """The add-on package this file belongs to: already imported (an enabled add-on), else loaded."""
    for module in list(sys.modules.values()):
        path = getattr(module, "__file__", None) or ""
        if path and os.path.realpath(os.path.dirname(path)) == HERE and path.endswith("__init__.py"):
            return module
    folder = os.path.basename(HERE)
    name = folder if folder.isidentifier() and folder != "addon" else "motionclr_addon"
    spec = importlib.util.spec_from_file_location(
        name, os.path.join(HERE, "__init__.py"), submodule_search_locations=[HERE]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints the usage too: the promise is one line
        _fail(message)


def _int_in(lo, hi, what):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be in [{lo}, {hi}], got {value}")
        return value

    return parse


def _finite(what):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{what} must be a finite number, got {text!r}")
        return value

    return parse


def _parse(argv):
    p = _Parser(prog="blender -b FILE.blend --python addon/cli.py --", description=__doc__.split("\n")[0])
    p.add_argument(
        "--blend", help="open this .blend first (for Blender as a Python module: python cli.py -- --blend F)"
    )
    p.add_argument("--prompt", required=True)
    p.add_argument("--armature", required=True, help="armature object of the .blend ('preview': build the preview rig)")
    p.add_argument("--out", required=True, help="the .blend to write (OUT.npy is written beside it)")
    p.add_argument("--seconds", type=_finite("--seconds"), default=6.0)
    p.add_argument("--seed", type=_int_in(0, 2**64 - 1, "--seed"), default=1)
    p.add_argument("--steps", type=_int_in(1, 1000, "--steps"), default=10)
    p.add_argument("--sampler", default="dpmpp", choices=("ddim", "dpmpp", "dpmpp-sde"))
    p.add_argument(
        "--guidance", type=_finite("--guidance"), default=None, help="default: the model file's default_guidance"
    )
    p.add_argument("--edits", help="edit plan JSON file (docs/editing.md)")
    p.add_argument("--rig-map", help='JSON file {"joint": "bone", ...} overriding the detected bone map')
    p.add_argument("--model", default="", help="model .safetensors (default: the bundled model)")
    p.add_argument("--bvh", help="also write the engine's joints as BVH here")
    p.add_argument("--threads", type=_int_in(0, 1 << 16, "--threads"), default=0, help="0: every core")
    return p.parse_args(argv)


def _read_json(path, what):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except OSError as exc:
        _fail(f"cannot read the {what} {path}: {exc.strerror}")
    except UnicodeDecodeError as exc:
        _fail(f"the {what} {path} is not UTF-8 text (byte {exc.start}: {exc.reason})")
    except json.JSONDecodeError as exc:
        _fail(f"the {what} {path} is not valid JSON: {exc}")
    except RecursionError:
        _fail(f"the {what} {path} is nested too deeply")


def _check_outputs(atomic_io, out, npy, bvh):
    """Every output path, before minutes of generation: a read-only folder used to surface as a
    traceback after the run, an unwritable --bvh after the .blend and .npy were already written."""
    try:
        atomic_io.check_writable_folder(out, "--out")
        if bvh:
            atomic_io.check_writable_folder(bvh, "--bvh")
    except OSError as exc:
        _fail(str(exc))
    if os.path.exists(npy):
        print(f"motionclr cli: note: {npy} exists and will be replaced by this take's joints", flush=True)


def main(argv):
    args = _parse(argv)
    if args.blend:
        if not os.path.isfile(args.blend):
            _fail(f"--blend file not found: {args.blend}")
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend))
    if not args.out.endswith(".blend"):
        _fail(f"--out must name a .blend file, got {args.out}")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        _fail(f"the folder of --out does not exist: {out_dir}")
    if args.model and not os.path.isfile(args.model):
        _fail(f"model file not found: {args.model}")
    addon = _addon_package()
    atomic_io = importlib.import_module(addon.__name__ + ".atomic_io")
    npy = os.path.splitext(os.path.abspath(args.out))[0] + ".npy"
    _check_outputs(atomic_io, args.out, npy, args.bvh)
    if not hasattr(bpy.types.Scene, "motionclr"):
        addon.register()
    api = importlib.import_module(addon.__name__ + ".api")
    takes = importlib.import_module(addon.__name__ + ".takes")
    native = importlib.import_module(addon.__name__ + ".native")
    retarget_apply = importlib.import_module(addon.__name__ + ".retarget_apply")
    scene_time = importlib.import_module(addon.__name__ + ".scene_time")
    rigify_controls = importlib.import_module(addon.__name__ + ".rigify_controls")
    context = bpy.context
    settings = context.scene.motionclr

    if args.armature == "preview":
        arm = takes.preview_armature(context)
    else:
        arm = bpy.data.objects.get(args.armature)
        if arm is None:
            names = [o.name for o in bpy.data.objects if o.type == "ARMATURE"]
            _fail(
                f"no object '{args.armature}' in {bpy.data.filepath or 'the file'} (armatures: {', '.join(names) or 'none'})"
            )
        if arm.type != "ARMATURE":
            _fail(f"'{args.armature}' is a {arm.type.lower()}, not an armature")
    if args.rig_map:
        mapping = _read_json(args.rig_map, "rig map")
        mapping = mapping.get("bone_map", mapping) if isinstance(mapping, dict) else None
        if not isinstance(mapping, dict):
            _fail(f"the rig map {args.rig_map} must be a JSON object of joint -> bone")
        joints = set(native.load().JOINT_NAMES)
        settings.bone_overrides.clear()
        for joint, bone in mapping.items():
            if joint not in joints:
                _fail(f"rig map: '{joint}' is not an engine joint (joints: {', '.join(native.load().JOINT_NAMES)})")
            item = settings.bone_overrides.add()
            item.joint, item.bone, item.name = joint, str(bone), joint
    edits = _read_json(args.edits, "edit plan") if args.edits else None

    # The panel's request, from the options: unset ones are the engine's (the model's) defaults.
    keys = {"seed": args.seed, "steps": args.steps, "sampler": args.sampler}
    keys.update({k: v for k, v in (("guidance", args.guidance), ("edits", edits)) if v is not None})
    try:
        request = api.new_request(args.prompt, args.seconds, **keys)
        pending = api.prepare(
            context, request, arm=arm, model=args.model, on_progress=api.print_progress, threads=args.threads
        )
        made = api.run_sync(context, pending)
    except retarget_apply.RigError as exc:
        _fail(str(exc))
    except (ValueError, FileNotFoundError, ImportError, RuntimeError) as exc:
        _fail(str(exc))
    if not made:
        _fail("generation was cancelled", code=1)
    for message in pending.coverage_warnings():
        print(f"motionclr cli: warning: prompt {message}", file=sys.stderr, flush=True)
    take, report = made[0]
    joints = takes.load_joints(take)
    # Blender saves a .blend through a temporary "OUT.blend@" and a rename; the others go through
    # atomic_io, so a full disk or a kill keeps the previous files whole.
    bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.out), check_existing=False)
    try:
        atomic_io.save_npy(npy, joints)
        if args.bvh:
            atomic_io.write_text(args.bvh, native.load().joints_to_bvh(joints, native.load().FPS))
    except OSError as exc:
        _fail(f"cannot write {exc.filename or 'the take'}: {exc.strerror or exc}", code=1)
    t = pending.timings
    # Scene time, as the artist sees it in the file: seconds and the keyed scene frames.
    scene = bpy.context.scene
    fps = scene_time.scene_fps(scene)
    keyed = takes.take_scene_frames(take, scene)
    print(
        f"motionclr cli: take '{take.name}' on '{arm.name}' (preset {take.preset}, "
        f"{take.frames / native.load().FPS:.1f} s: frames {take.frame_start}-{take.frame_start + keyed - 1} at {fps:g} fps): "
        f"engine {t['engine']:.2f} s, retarget {t['retarget']:.2f} s, keyframes {t['keyframe']:.2f} s",
        flush=True,
    )
    if isinstance(report, dict) and report.get("rigify"):
        print(f"motionclr cli: {rigify_controls.describe(report['rigify'])}", flush=True)
    print(f"motionclr cli: wrote {os.path.abspath(args.out)} and {npy}" + (f" and {args.bvh}" if args.bvh else ""))


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
