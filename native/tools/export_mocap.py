"""Turns an animation Blender can import into the input of `python -m training.import_mocap`.

    blender -b --factory-startup --python native/tools/export_mocap.py -- \\
        --in FILE.fbx|FILE.glb|FILE.gltf|FILE.bvh|FILE.blend --out DIR \\
        [--skeleton PRESET|FILE.json] [--armature NAME] [--caption TEXT]
    python native/tools/export_mocap.py -- ...        (PyPI's `bpy` module, same options)

Imports the file with Blender's own importer, picks the humanoid armature (the one whose bones
the add-on's bone-map presets detect best; --armature to name it), and checks its skeleton with
the add-on's detection (addon/rig_presets.py over rigs/*.json, the chain fill for unnamed hands
and feet: the same names the add-on's retargeting and training.import_mocap use). Then writes,
for every action that animates the armature's bones, one BVH into DIR (`<file>_<action>.bvh`,
or `<file>.bvh` for a file with one action) and a captions stub `DIR/captions.tsv` (header
`file`, `text`, `source`; one row per BVH with the --caption text, else an empty text to fill
in: import_mocap skips a row without text, and a file without a caption row).

The BVH is the armature's evaluated pose in world space (the object's transform, an FBX's
centimetre scale or Y-up rotation included), at the scene's frame rate, in Blender units, with the
rig's own bone names. Each joint has 6 channels (position and rotation, like the Bandai-Namco
files), so stretching or translated bones are exact. Only the bone tree that holds the pelvis is
written (another root, such as an IK target, is left out). import_mocap finds units, up axis and
frame rate itself and detects the skeleton from the same presets; when --skeleton was needed
here, pass the same --skeleton to import_mocap (the command this prints does).

On Debian's Blender 3.4 two importers need a shim, both applied here: the BVH importer's 'rU'
open mode (gone in Python 3.11) and the glTF importer's `numpy.bool` (gone in NumPy 1.24-1.26).

Exit status: 0 on success, 2 with one `export_mocap: error: ...` line when the file cannot be
imported, has no armature or no animation on it, or its skeleton lacks joints the motion needs
(named).
"""

import argparse
import importlib
import math
import os
import re
import sys
import types

import bpy
from mathutils import Matrix

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ADDON_DIR = os.path.join(REPO, "addon")
_PACKAGE = "_motionclr_addon_files"


class ExportError(Exception):
    pass


def rig_presets():
    """The add-on's rig_presets module (pure Python: no bpy, no engine), as training.import_mocap
    loads it: the add-on folder mounted as a bare package whose __init__ never runs."""
    if _PACKAGE not in sys.modules:
        package = types.ModuleType(_PACKAGE)
        package.__path__ = [ADDON_DIR]
        sys.modules[_PACKAGE] = package
    return importlib.import_module(f"{_PACKAGE}.rig_presets")


# ---------------------------------------------------------------- import


def _numpy_bool_shim():
    """Debian's Blender 3.4 runs its glTF importer on the system's NumPy, where the alias
    `numpy.bool` (removed in NumPy 1.24, back as a real type in 2.0) is missing; the importer
    uses it as the builtin bool, which is what the alias meant."""
    try:
        import numpy
    except ImportError:
        return
    if "bool" not in numpy.__dict__:
        numpy.bool = bool


def _bvh_open_shim():
    """Blender 3.4's BVH importer opens files with mode 'rU', which Python 3.11 removed; its
    module's open() drops the 'U' (newer importers open with 'r')."""
    try:
        from io_anim_bvh import import_bvh
    except ImportError:
        return
    import builtins

    def open_without_u(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

    import_bvh.open = open_without_u  # a module global shadows the builtin in read_bvh


def import_file(path):
    """Imports `path` into an empty scene with Blender's importer for its extension."""
    if not os.path.isfile(path):
        raise ExportError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".blend":
        bpy.ops.wm.open_mainfile(filepath=path)
        return
    bpy.ops.wm.read_homefile(use_empty=True)
    if ext in (".glb", ".gltf"):
        _numpy_bool_shim()
    elif ext == ".bvh":
        _bvh_open_shim()
    try:
        if ext == ".fbx":
            result = bpy.ops.import_scene.fbx(filepath=path)
        elif ext in (".glb", ".gltf"):
            result = bpy.ops.import_scene.gltf(filepath=path)
        elif ext == ".bvh":
            result = bpy.ops.import_anim.bvh(filepath=path, update_scene_fps=True, update_scene_duration=True)
        else:
            raise ExportError(f"{path}: not a file this tool imports (.fbx, .glb, .gltf, .bvh, .blend)")
    except RuntimeError as exc:  # an importer's error report
        raise ExportError(f"{path}: Blender could not import it: {str(exc).strip()}") from exc
    if "FINISHED" not in result:
        raise ExportError(f"{path}: Blender's importer did not finish ({', '.join(result)})")


# ---------------------------------------------------------------- armature, actions, skeleton


def _fcurves(action):
    """The F-curves of an action, on Blender 3.x-4.x (action.fcurves) and 4.4+/5.x (layered)."""
    layers = getattr(action, "layers", None)
    if layers:
        for layer in layers:
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", ()):
                    yield from bag.fcurves
        return
    if hasattr(action, "fcurves"):
        yield from action.fcurves


_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


def animated_bones(action):
    out = set()
    for fc in _fcurves(action):
        m = _BONE_PATH.match(fc.data_path)
        if m:
            out.add(m.group(1).replace('\\"', '"').replace("\\\\", "\\"))
    return out


def actions_of(arm):
    """The actions that key this armature's bones, in name order."""
    names = {b.name for b in arm.data.bones}
    return sorted((a for a in bpy.data.actions if animated_bones(a) & names), key=lambda a: a.name)


def topology(arm):
    """bone -> (parent, head, tail) in armature space (as the add-on's retarget_apply.topology)."""
    return {
        b.name: (b.parent.name if b.parent else None, tuple(b.head_local), tuple(b.tail_local)) for b in arm.data.bones
    }


def detect(arm, forced, presets_mod):
    """(preset name, joint -> bone) for this armature; raises ExportError naming missing joints."""
    names = [b.name for b in arm.data.bones]
    if forced is not None:
        mapping, _ = presets_mod.map_preset_onto(forced, names)
        mapping, _ = presets_mod.fill_from_topology(mapping, topology(arm))
        preset = forced["name"]
    else:
        det = presets_mod.detect(names, topology=topology(arm))
        mapping, preset = det.bone_map, det.preset
    missing = presets_mod.missing_joints(mapping)
    if missing:
        how = f"with preset {preset!r}" if preset else "by any preset"
        raise ExportError(
            f"armature {arm.name!r}: not a humanoid the presets know: {how}, no bone for the joints "
            f"{', '.join(missing)} (force a preset or give your own JSON preset with --skeleton)"
        )
    return preset, mapping


def load_forced(value, presets_mod):
    if not value:
        return None
    presets = presets_mod.load_presets()
    if value in presets:
        return presets[value]
    if value.lower().endswith(".json") and os.path.isfile(value):
        try:
            return presets_mod.preset_from_file(value)
        except presets_mod.PresetError as exc:
            raise ExportError(str(exc)) from exc
    raise ExportError(f"--skeleton {value!r}: neither a preset ({', '.join(sorted(presets))}) nor a JSON file")


def pick_armature(name, forced, presets_mod):
    """(armature, its actions, preset, bone map): the named one, else the animated armature the
    presets detect best."""
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if not arms:
        raise ExportError("the file has no armature (a skeleton with bones); this tool reads skeletal animation")
    if name:
        arms = [o for o in arms if o.name == name]
        if not arms:
            have = ", ".join(o.name for o in bpy.data.objects if o.type == "ARMATURE")
            raise ExportError(f"no armature named {name!r} (the file has: {have})")
    animated = [(o, actions_of(o)) for o in arms]
    animated = [(o, acts) for o, acts in animated if acts]
    if not animated:
        raise ExportError(
            "no animation on the armature"
            + ("s " if len(arms) > 1 else " ")
            + ", ".join(repr(o.name) for o in arms)
            + ": no action keys its bones"
        )
    errors = []
    best = None
    for arm, acts in animated:
        try:
            preset, mapping = detect(arm, forced, presets_mod)
        except ExportError as exc:
            errors.append(str(exc))
            continue
        key = (len(mapping), len(arm.data.bones))
        if best is None or key > best[0]:
            best = (key, arm, acts, preset, mapping)
    if best is None:
        raise ExportError("; ".join(errors))
    return best[1:]


# ---------------------------------------------------------------- BVH


def _tree(arm, top):
    """The bones of `top`'s tree, parents first (depth-first, children in name order)."""
    out = []

    def visit(bone):
        out.append(bone)
        for child in sorted(bone.children, key=lambda b: b.name):
            visit(child)

    visit(top)
    return out


def _rotation(m):
    """The rotation part of a 4x4 (uniform or per-axis scale removed)."""
    return m.to_3x3().normalized()


def write_bvh(path, arm, action, pelvis_bone, scene):
    """Writes the armature's evaluated world-space pose for each frame of `action`'s range."""
    top = arm.data.bones[pelvis_bone]
    while top.parent is not None:
        top = top.parent
    bones = _tree(arm, top)
    index = {b.name: k for k, b in enumerate(bones)}
    world = Matrix(arm.matrix_world)
    rest_pos = [world @ b.head_local for b in bones]
    rest_rot = [_rotation(world @ b.matrix_local) for b in bones]

    ad = arm.animation_data or arm.animation_data_create()
    for track in ad.nla_tracks:
        track.mute = True
    for pb in arm.pose.bones:  # bones the action leaves alone stay at rest, not at another take's pose
        pb.location = (0, 0, 0)
        pb.rotation_quaternion = (1, 0, 0, 0)
        pb.rotation_euler = (0, 0, 0)
        pb.rotation_axis_angle = (0, 0, 1, 0)
        pb.scale = (1, 1, 1)
    ad.action = action
    if hasattr(ad, "action_slot") and ad.action_slot is None and len(getattr(action, "slots", ())):
        ad.action_slot = action.slots[0]
    start, end = action.frame_range
    first, last = int(math.floor(start + 1e-6)), int(math.ceil(end - 1e-6))
    last = max(last, first + 1)

    rows = []
    previous = [None] * len(bones)
    for frame in range(first, last + 1):
        scene.frame_set(frame)
        pose = [world @ arm.pose.bones[b.name].matrix for b in bones]
        pos = [m.translation.copy() for m in pose]
        rot = [_rotation(m) @ rest_rot[k].transposed() for k, m in enumerate(pose)]
        values = []
        for k, b in enumerate(bones):
            if b.parent is None or b.parent.name not in index:
                local_t, local_r = pos[k], rot[k]
            else:
                p = index[b.parent.name]
                inv = rot[p].transposed()
                local_t = inv @ (pos[k] - pos[p])
                local_r = inv @ rot[k]
            # Channels "Zrotation Xrotation Yrotation": R = Rz Rx Ry, Blender's Euler order 'YXZ'.
            euler = local_r.to_euler("YXZ", previous[k]) if previous[k] is not None else local_r.to_euler("YXZ")
            previous[k] = euler
            values += [local_t.x, local_t.y, local_t.z]
            values += [math.degrees(euler.z), math.degrees(euler.x), math.degrees(euler.y)]
        rows.append(" ".join(f"{v:.6f}" for v in values))

    lines = ["HIERARCHY"]
    channels = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"

    def emit(bone, depth):
        pad = "\t" * depth
        k = index[bone.name]
        if bone.parent is None:
            offset = rest_pos[k]
            lines.append(f"{pad}ROOT {bone.name}")
        else:
            offset = rest_pos[k] - rest_pos[index[bone.parent.name]]
            lines.append(f"{pad}JOINT {bone.name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {offset.x:.6f} {offset.y:.6f} {offset.z:.6f}")
        lines.append(f"{pad}\t{channels}")
        children = sorted(bone.children, key=lambda b: b.name)
        for child in children:
            emit(child, depth + 1)
        if not children:
            tail = world @ bone.tail_local - rest_pos[k]
            lines.append(f"{pad}\tEnd Site")
            lines.append(pad + "\t{")
            lines.append(f"{pad}\t\tOFFSET {tail.x:.6f} {tail.y:.6f} {tail.z:.6f}")
            lines.append(pad + "\t}")
        lines.append(pad + "}")

    if any(" " in b.name or not b.name for b in bones):
        bad = next(b.name for b in bones if " " in b.name or not b.name)
        raise ExportError(f"bone {bad!r}: a BVH joint name cannot contain spaces; rename the bone")
    emit(top, 0)
    fps = scene.render.fps / scene.render.fps_base
    lines += ["MOTION", f"Frames: {len(rows)}", f"Frame Time: {1.0 / fps:.8f}"]
    lines += rows
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8", newline="\n") as f:
        f.write("\n".join(lines) + "\n")
    os.replace(tmp, path)
    return {"frames": len(rows), "fps": fps, "joints": len(bones)}


def _safe(name):
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "take"


def export(in_path, out_dir, skeleton=None, armature=None, caption=""):
    """Does the whole job; returns the list of written BVH files' records. Raises ExportError."""
    presets_mod = rig_presets()
    forced = load_forced(skeleton, presets_mod)
    import_file(in_path)
    arm, acts, preset, mapping = pick_armature(armature, forced, presets_mod)
    scene = bpy.context.scene
    os.makedirs(out_dir, exist_ok=True)
    stem = _safe(os.path.splitext(os.path.basename(in_path))[0])
    written = []
    for action in acts:
        name = f"{stem}.bvh" if len(acts) == 1 else f"{stem}_{_safe(action.name)}.bvh"
        info = write_bvh(os.path.join(out_dir, name), arm, action, mapping["pelvis"], scene)
        written.append(dict(info, file=name, action=action.name))
    captions = os.path.join(out_dir, "captions.tsv")
    old = []
    if os.path.isfile(captions):  # a folder collecting several exports keeps its other rows
        with open(captions, encoding="utf-8") as f:
            old = [line.rstrip("\n") for line in f.readlines()[1:] if line.strip()]
    mine = {w["file"] for w in written}
    keep = [line for line in old if line.split("\t", 1)[0] not in mine]
    text = " ".join(caption.split())
    new = [f"{w['file']}\t{text}\texport_mocap:{os.path.basename(in_path)}" for w in written]
    with open(captions + ".tmp", "w", encoding="utf-8", newline="\n") as f:
        f.write("file\ttext\tsource\n" + "".join(line + "\n" for line in keep + new))
    os.replace(captions + ".tmp", captions)
    return {"armature": arm.name, "preset": preset, "bone_map": mapping, "files": written, "captions": captions}


def main(argv):
    parser = argparse.ArgumentParser(prog="export_mocap.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--in", dest="inp", required=True, help="FBX, glTF (.glb/.gltf), BVH or .blend file")
    parser.add_argument("--out", required=True, help="folder for the BVH files and captions.tsv")
    parser.add_argument("--skeleton", default=None, help="force a preset (rigs/*.json name) or a preset JSON file")
    parser.add_argument("--armature", default=None, help="the armature object to export (default: detected)")
    parser.add_argument("--caption", default="", help="caption text for every exported file (default: empty)")
    args = parser.parse_args(argv)
    try:
        res = export(os.path.abspath(args.inp), os.path.abspath(args.out), args.skeleton, args.armature, args.caption)
    except ExportError as exc:
        print(f"export_mocap: error: {exc}", file=sys.stderr)
        sys.stderr.flush()
        return 2
    print(f"export_mocap: armature {res['armature']!r}, skeleton {res['preset'] or 'chain'}")
    for w in res["files"]:
        print(f"export_mocap: wrote {w['file']} ({w['frames']} frames at {w['fps']:g} fps, action {w['action']!r})")
    hint = f" --skeleton {args.skeleton}" if args.skeleton else ""
    print(f"export_mocap: captions stub {res['captions']}" + ("" if args.caption else " (fill in the text column)"))
    print(
        f"export_mocap: next: python -m training.import_mocap --bvh {os.path.abspath(args.out)} "
        f"--captions {res['captions']} --out DATASET{hint}"
    )
    sys.stdout.flush()
    return 0


def _argv():
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1 :]
    return [] if os.path.basename(sys.argv[0]).startswith("blender") else sys.argv[1:]


if __name__ == "__main__":
    code = main(_argv())
    if code:
        sys.exit(code)
