"""A real glTF file: the Quaternius-like character exported by Blender's glTF add-on and imported
back (the importer picks its own bone orientations, the object gets scale 100), then retargeted.
Debian's Blender 3.4 glTF importer stops on NumPy >= 1.24 (it uses the removed `np.bool`), so
this runs where the importer works (the PyPI bpy lane) and says why it skips elsewhere. The
retarget is checked on the evaluated pose (bone directions against the source joints, lengths).
"""

import os
import tempfile

import bpy
import rig_builders
from test_retarget import RetargetCase


class GltfRoundTrip(RetargetCase):
    def setUp(self):
        super().setUp()
        self._dir = tempfile.TemporaryDirectory(prefix="motionclr-gltf-")
        self.addCleanup(self._dir.cleanup)
        self.tmp = self._dir.name

    def test_imported_gltf_character_at_scale_100(self):
        for obj in list(bpy.data.objects):
            bpy.data.objects.remove(obj)
        arm = rig_builders.gltf_like()
        body = rig_builders.mesh_bound_to(arm)
        # A skin, so the exporter writes the bones as glTF joints: one vertex group per bone.
        for k, bone in enumerate(arm.data.bones):
            body.vertex_groups.new(name=bone.name).add([k % 3], 1.0, "REPLACE")
        path = os.path.join(self.tmp, "quaternius.glb")
        bpy.ops.export_scene.gltf(filepath=path, export_format="GLB")
        for obj in list(bpy.data.objects):
            bpy.data.objects.remove(obj)
        try:
            bpy.ops.import_scene.gltf(filepath=path)
        except (RuntimeError, AttributeError) as exc:
            self.skipTest(f"this Blender's glTF importer fails here: {str(exc).splitlines()[-1][:160]}")
        obj = next(o for o in bpy.data.objects if o.type == "ARMATURE")
        # The exporter wrote the object's scale 100 on the armature node; the importer keeps it and
        # chose its own bone tails (glTF joints have none): leaf bones of a few millimetres.
        self.assertAlmostEqual(obj.scale[0], 100.0, places=4)
        print(
            f"  imported {obj.name}: {len(obj.data.bones)} bones, scale {obj.scale[0]:g}, shortest bone "
            f"{min(b.length for b in obj.data.bones) * obj.scale[0] * 1000:.1f} mm"
        )
        for motion in ("walk", "wave"):
            _, report, worst = self.check_rig(obj, motion, 0.5)
            self.assertEqual(
                (report["bone_map"]["left_wrist"], report["bone_map"]["right_wrist"]), ("Palm.L", "Palm.R")
            )
            print(
                f"  {motion}: rest deviation {report['rest_deviation']:.1e}, max direction error {max(worst.values()):.4f} deg"
            )
