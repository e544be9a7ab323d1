// Motion I/O: the engine's 22-joint HumanML3D skeleton, the 263-d features <-> joint positions,
// and the writers for generated takes (BVH, NPY, JSON). What the CLI, the Python module and
// embedders need to use a GenerateRow's features and joints.
//
// Joint matrices are [T, 66]: row t holds joints 0..21 as x, y, z (the row-major view of a
// new_joints [T, 22, 3] array). Units are metres, Y up, the figure initially facing +Z.
#pragma once
#include <array>
#include <string>

#include "motionclr/types.h"

namespace motionclr::motion {

constexpr int kNumJoints = 22;
constexpr int kFeatureDim = 263;  // 4 + 21*3 + 21*6 + 22*3 + 4
constexpr double kFps = 20.0;
// A foot is in contact where its squared displacement per frame is below this (HumanML3D).
constexpr double kFootContactThreshold = 0.002;

// SMPL joint names in HumanML3D order.
extern const std::array<const char*, kNumJoints> kJointNames;
// Parent of each joint (-1 for the pelvis); parents precede children.
extern const std::array<int, kNumJoints> kParents;

// recover_from_ric: features [T, 263] -> joints [T, 66]. Uses only the root (0..3) and RIC
// (4..66) slices, integrating the root yaw and XZ velocity from frame 0 (facing +Z at the
// origin). Throws motionclr::Error if the matrix is not [T, 263].
Mat recover_from_ric(const Mat& features);

// HumanML3D's process_file: joints [T, 66] (T >= 2) -> features [T-1, 263]. Steps: retarget
// to the dataset's skeleton (scaled by leg length), put the lowest joint on the floor, move
// frame 0's root to the XZ origin and turn it to face +Z, detect foot contacts, solve
// HumanML3D's IK (including its hip-order quirk and identity root at frame 0) with the facing
// direction smoothed by a Gaussian (sigma 20, mode nearest), then assemble root velocities, RIC
// positions, 6-D rotations and local velocities. Throws motionclr::Error on bad shapes or
// non-finite input.
Mat joints_to_features(const Mat& joints, double feet_threshold = kFootContactThreshold);

// [T, 22, 3] float32 .npy, the layout of HumanML3D's new_joints files.
void write_joints_npy(const std::string& path, const Mat& joints);

// {"fps": 20, "joints": [[[x, y, z] x 22] x T], "joint_names": [...], "parents": [...]}.
// Values are printed with the fewest digits that read back as the same float.
std::string joints_to_json(const Mat& joints, double fps = kFps);
void write_joints_json(const std::string& path, const Mat& joints, double fps = kFps);

struct BvhOptions {
  double fps = kFps;
  // The pelvis (children: hips, spine_1) and spine_3 (neck, clavicles) have several child
  // bones, and one rotation can only place all of them if their rest directions have the
  // same relative angles as in the motion. The target skeleton's straight T-pose directions do
  // not (SMPL hips point down and sideways), so by default the rest directions of those six
  // bones are fitted to the motion: the child bones' average shape in the best-aligned frame,
  // with the target lengths. All other bones keep the target skeleton's rest offsets. false
  // keeps them exactly; the branching joints then get a least-squares rotation.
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
