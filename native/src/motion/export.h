// Writers for generated motions: joints [T, 66] (see features.h) to .npy, JSON and BVH.
#pragma once
#include <string>

#include "core/tensor.h"
#include "motion/skeleton.h"

namespace motionclr::motion {

// [T, 22, 3] float32 .npy, the layout of HumanML3D's new_joints files.
void write_joints_npy(const std::string& path, const Mat& joints);
Tensor joints_tensor(const Mat& joints);  // [T, 22, 3]

// {"fps": 20, "joints": [[[x, y, z] x 22] x T], "joint_names": [...], "parents": [...]}.
// Values are printed with the fewest digits that read back as the same float.
std::string joints_to_json(const Mat& joints, double fps = kFps);
void write_joints_json(const std::string& path, const Mat& joints, double fps = kFps);

struct BvhOptions {
  double fps = kFps;
  // The pelvis (children: hips, spine_1) and spine_3 (neck, clavicles) have several child
  // bones, and one rotation can only place all of them if their rest directions have the
  // same relative angles as in the motion. kTargetOffsets' straight T-pose directions do not
  // (SMPL hips point down and sideways), so by default the rest directions of those six bones
  // are fitted to the motion: the child bones' average shape in the best-aligned frame, with
  // the target lengths. All other bones keep the target skeleton's rest offsets. false keeps
  // kTargetOffsets exactly; the branching joints then get a least-squares rotation.
  bool fit_branch_rest_to_motion = true;
};

// BVH text: HIERARCHY with the SMPL joint names, the pelvis with 6 channels (Xposition
// Yposition Zposition Zrotation Yrotation Xrotation), every other joint 3 (Zrotation Yrotation
// Xrotation, i.e. local R = Rz * Ry * Rx, angles in degrees), End Sites on the five leaf
// joints, and one MOTION line per frame. Root OFFSET is 0 and its position channels are the
// absolute pelvis position, so readers that add the offset and those that do not agree.
// Rotations come from a per-bone solve: a joint with one child gets the swing (shortest
// rotation) that points its rest child offset along the actual bone; a joint with several
// children gets the best-fit (Kabsch) rotation of its child offsets; leaves get none. Euler
// angles are kept continuous from frame to frame. For input whose bone lengths match the
// target skeleton, BVH forward kinematics reproduces the positions to well under 1 mm.
std::string joints_to_bvh(const Mat& joints, const BvhOptions& options = {});
void write_bvh(const std::string& path, const Mat& joints, const BvhOptions& options = {});

}  // namespace motionclr::motion
