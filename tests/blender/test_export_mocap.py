"""native/tools/export_mocap.py: an animation on a humanoid, exported by Blender's own FBX and glTF
exporters, goes through `export_mocap.py` (a subprocess: `blender -b` on the Blender lane, the
PyPI bpy module's Python on that lane) and then `python -m training.import_mocap`; the imported
joints match the source animation's bones in Blender, and bad inputs fail with a clear message.
"""

import json
import math
import os
import shutil
import subprocess
import sys
import unittest

import bpy
import demo_character
from addon_case import REPO, AddonTestCase
from mathutils import Matrix, Quaternion, Vector

SCRIPT = os.path.join(REPO, "native", "tools", "export_mocap.py")
P = "mixamorig:"
FPS = 24
LAST = 49  # frames 1..49: 2 s at 24 fps
# Engine joint -> the demo character's bone whose head plays it (independent of the presets).
CHECKED = {0: "Hips", 15: "Head", 20: "LeftHand", 5: "RightLeg", 11: "RightToeBase"}
# The importer turns a Z-up file to Y up: (x, y, z) -> (x, z, -y) (training/data/mocap_skeleton.py).
TO_Y_UP = Matrix(((1, 0, 0), (0, 0, 1), (0, -1, 0)))


def export_command(args):
    """export_mocap.py as a subprocess, on this lane's Blender."""
    if os.path.basename(bpy.app.binary_path or "").startswith("blender"):
        return [bpy.app.binary_path, "-b", "--factory-startup", "-noaudio", "--python", SCRIPT, "--", *args]
    return [sys.executable, SCRIPT, "--", *args]  # PyPI bpy: the module's own Python


def python3():
    """A Python with the training package's dependencies (numpy, scipy): not Blender's own."""
    return shutil.which("python3") or sys.executable


def run(cmd, **kw):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO, **kw)


def key_walk(arm):
    """2 s of motion keyed in world terms: the hips travel 1.2 m forward (-Y) with a bob and a
    turn, the left arm swings down and up, the right knee bends."""
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, LAST
    hips, arm_l, knee_r = (arm.pose.bones[P + n] for n in ("Hips", "LeftArm", "RightLeg"))
    for pb in (hips, arm_l, knee_r):
        pb.rotation_mode = "QUATERNION"
    for f in range(1, LAST + 1):
        t = (f - 1) / FPS
        turn = Matrix.Rotation(0.3 * t, 4, "Z")
        rest = hips.bone.matrix_local
        hips.matrix = Matrix.Translation((0.1 * t, -0.6 * t, 0.04 * math.sin(6 * t))) @ turn @ rest
        bpy.context.view_layer.update()
        arm_l.rotation_quaternion = Quaternion((0, 0, 1), 0.9 * math.sin(3 * t))
        knee_r.rotation_quaternion = Quaternion((1, 0, 0), 0.8 * abs(math.sin(2 * t)))
        for pb in (hips, arm_l, knee_r):
            pb.keyframe_insert("location", frame=f)
            pb.keyframe_insert("rotation_quaternion", frame=f)
    arm.animation_data.action.name = "Walk"


def select_only(obj):
    """Selects `obj` and its children (the character's mesh): the factory scene's light and
    camera stay out of the exported files (PyPI bpy 5.0's FBX importer fails on a light)."""
    for o in bpy.context.scene.objects:
        o.select_set(o == obj or o.parent == obj)
    bpy.context.view_layer.objects.active = obj


def source_joints(arm, frames):
    """frame -> {joint index: world head (Blender, metres)} of the CHECKED bones."""
    out = {}
    for f in frames:
        bpy.context.scene.frame_set(f)
        w = Matrix(arm.matrix_world)
        out[f] = {j: (w @ arm.pose.bones[P + b].head).copy() for j, b in CHECKED.items()}
    return out


_READ = """
import json, pathlib, sys
from training import import_mocap as im
joints, info = im.load_clip(pathlib.Path(sys.argv[1]), None)
print(json.dumps({"joints": joints.tolist(), "info": info}))
"""


class ExportMocapTest(AddonTestCase):
    def _character(self):
        arm = demo_character.build(geometry=True)
        key_walk(arm)
        return arm

    def _export(self, src, out, *extra):
        res = run(export_command(["--in", src, "--out", out, *extra]))
        return res

    def test_fbx_and_gltf_round_trip(self):
        arm = self._character()
        # Every 0.25 s: whole frames at 24 fps (source) and at 20 fps (the import's rate).
        checked = {k: 1 + 6 * (k // 5) for k in range(0, 41, 5)}
        source = source_joints(arm, sorted(checked.values()))
        select_only(arm)
        files = {
            "fbx": os.path.join(self.tmp, "walker.fbx"),
            "glb": os.path.join(self.tmp, "walker.glb"),
        }
        bpy.ops.export_scene.fbx(filepath=files["fbx"], use_selection=True)
        bpy.ops.export_scene.gltf(filepath=files["glb"], export_format="GLB", use_selection=True)
        for kind, path in files.items():
            with self.subTest(kind):
                out = os.path.join(self.tmp, f"mocap_{kind}")
                res = self._export(path, out, "--caption", "a person walks forward")
                self.assertEqual(res.returncode, 0, res.stdout[-2000:] + res.stderr[-3000:])
                self.assertIn("skeleton mixamo", res.stdout)
                bvh = os.path.join(out, "walker.bvh")
                self.assertTrue(os.path.isfile(bvh), os.listdir(out))
                with open(os.path.join(out, "captions.tsv"), encoding="utf-8") as f:
                    rows = [line.rstrip("\n").split("\t") for line in f]
                self.assertEqual(rows[0], ["file", "text", "source"])
                self.assertEqual(rows[1][:2], ["walker.bvh", "a person walks forward"])

                read = run([python3(), "-c", _READ, bvh])
                self.assertEqual(read.returncode, 0, read.stderr[-3000:])
                got = json.loads(read.stdout.strip().splitlines()[-1])
                info, joints = got["info"], got["joints"]
                self.assertEqual(info["skeleton"], "mixamo")
                self.assertEqual((info["unit"], info["up"]), ("m", "+Z"))
                self.assertAlmostEqual(info["source_fps"], FPS, places=2)
                self.assertEqual(len(joints), 41)  # 2 s at 20 fps, both ends
                worst = 0.0
                for k, f in checked.items():
                    for j, want in source[f].items():
                        err = (Vector(joints[k][j]) - TO_Y_UP @ want).length
                        worst = max(worst, err)
                        self.assertLess(err, 0.01, f"{kind}: joint {j} ({CHECKED[j]}) at 20 fps frame {k}")
                travel_src = TO_Y_UP @ (source[checked[40]][0] - source[checked[0]][0])
                travel = Vector(joints[40][0]) - Vector(joints[0][0])
                self.assertGreater(travel_src.length, 1.2)
                self.assertLess((travel - travel_src).length, 0.01, f"{kind}: root travel {travel} vs {travel_src}")
                print(f"  {kind}: worst joint error {worst * 1000:.2f} mm, root travel {travel.length:.3f} m")

                ds = os.path.join(self.tmp, f"dataset_{kind}")
                imp = run(
                    [python3(), "-m", "training.import_mocap", "--bvh", out, "--captions",
                     os.path.join(out, "captions.tsv"), "--out", ds]
                )  # fmt: skip
                self.assertEqual(imp.returncode, 0, imp.stdout[-2000:] + imp.stderr[-3000:])
                with open(os.path.join(ds, "report.json"), encoding="utf-8") as f:
                    report = json.load(f)
                self.assertEqual(report["summary"]["files_imported"], 1, report)
                self.assertEqual(report["summary"]["skeletons"], ["mixamo"])
                self.assertEqual(report["rejected_files"], [])

        # A BVH goes through Blender's BVH importer (Blender 3.4's needs its 'rU' mode shimmed)
        # and comes out as the same motion.
        again = os.path.join(self.tmp, "mocap_bvh")
        res = self._export(os.path.join(self.tmp, "mocap_glb", "walker.bvh"), again)
        self.assertEqual(res.returncode, 0, res.stdout[-2000:] + res.stderr[-3000:])
        first, second = (
            json.loads(run([python3(), "-c", _READ, os.path.join(d, "walker.bvh")]).stdout.splitlines()[-1])["joints"]
            for d in (os.path.join(self.tmp, "mocap_glb"), again)
        )
        self.assertEqual(len(first), len(second))
        worst = max((Vector(a) - Vector(b)).length for fa, fb in zip(first, second) for a, b in zip(fa, fb))
        self.assertLess(worst, 1e-4)

    def test_errors_name_the_problem(self):
        # A mesh alone: no armature.
        bpy.ops.mesh.primitive_cube_add()
        select_only(bpy.context.active_object)
        mesh_only = os.path.join(self.tmp, "cube.fbx")
        bpy.ops.export_scene.fbx(filepath=mesh_only, use_selection=True)
        res = self._export(mesh_only, os.path.join(self.tmp, "o1"))
        self.assertEqual(res.returncode, 2, res.stdout[-1500:] + res.stderr[-1500:])
        self.assertIn("export_mocap: error:", res.stderr)
        self.assertIn("no armature", res.stderr)

        # A humanoid without animation.
        bpy.ops.wm.read_homefile(use_factory_startup=True)
        select_only(demo_character.build(geometry=True))
        still = os.path.join(self.tmp, "still.glb")
        bpy.ops.export_scene.gltf(filepath=still, export_format="GLB", use_selection=True)
        res = self._export(still, os.path.join(self.tmp, "o2"))
        self.assertEqual(res.returncode, 2, res.stdout[-1500:] + res.stderr[-1500:])
        self.assertIn("no animation", res.stderr)

        # An animated armature no preset knows: the missing joints are named.
        bpy.ops.wm.read_homefile(use_factory_startup=True)
        arm = self._character()
        for k, b in enumerate(arm.data.bones):
            b.name = f"Bone{k:03d}"
        select_only(arm)
        odd = os.path.join(self.tmp, "odd.fbx")
        bpy.ops.export_scene.fbx(filepath=odd, use_selection=True)
        res = self._export(odd, os.path.join(self.tmp, "o3"))
        self.assertEqual(res.returncode, 2, res.stdout[-1500:] + res.stderr[-1500:])
        self.assertIn("no bone for the joints", res.stderr)
        self.assertIn("left_elbow", res.stderr)

        # A forced preset that does not fit names what is missing too.
        res = self._export(odd, os.path.join(self.tmp, "o4"), "--skeleton", "smpl22")
        self.assertEqual(res.returncode, 2, res.stderr[-1500:])
        self.assertIn("preset 'smpl22'", res.stderr)


if __name__ == "__main__":
    unittest.main()
