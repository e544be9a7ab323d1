// Internal: the rig and the bone map turned into what the per-frame solve needs (rest joint
// positions, the mapped-joint tree, which bones are placed in armature space).
#pragma once
#include <array>
#include <vector>

#include "motionclr/retarget.h"

namespace motionclr::retarget {

// HumanML3D joint indices used by name in the solver.
enum Joint : int {
  kPelvis = 0,
  kLHip = 1,
  kRHip = 2,
  kSpine1 = 3,
  kLKnee = 4,
  kRKnee = 5,
  kSpine2 = 6,
  kLAnkle = 7,
  kRAnkle = 8,
  kSpine3 = 9,
  kLFoot = 10,
  kRFoot = 11,
  kNeck = 12,
  kLCollar = 13,
  kRCollar = 14,
  kHead = 15,
  kLShoulder = 16,
  kRShoulder = 17,
  kLElbow = 18,
  kRElbow = 19,
  kLWrist = 20,
  kRWrist = 21
};  // the order of motionclr.JOINT_NAMES

extern const std::array<const char*, kJoints> kJointLabels;
extern const std::array<int, kJoints> kJointParents;

struct Prepared {
  BoneMap map{};                                // resolved: joint -> bone (-1 unmapped)
  std::array<bool, kJoints> usable{};           // mapped, or a leaf taken from its parent's tail
  std::array<Eigen::Vector3d, kJoints> rest{};  // armature-space rest position of usable joints
  std::array<int, kJoints> parent{};            // nearest usable ancestor joint (-1 for the pelvis)
  std::array<std::vector<int>, kJoints> children{};  // nearest usable descendants
  std::array<int, kJoints> primary{};  // the child whose segment is matched exactly (-1 none)
  std::vector<int> bone_joint;         // bone -> joint (-1 unmapped)
  std::vector<char> placed;            // mapped bone not under its mapped parent's bone
  std::vector<char> animated;          // rotation keyed (mapped or between mapped bones)
};

// Rest matrices within this distance of a rotation (max |R^T R - I| entry) are orthonormalised;
// importers leave about 3e-4 of float noise (glTF at object scale 100), a real shear is far more.
constexpr double kRestTolerance = 5e-3;

double rest_deviation(const Eigen::Matrix3d& r);
// A copy of the rig with every rest rotation made exactly orthonormal; throws Error naming a bone
// whose rest is sheared, scaled or mirrored (with its measured deviation), or a broken hierarchy.
// max_corrected receives the largest deviation that was corrected.
Rig conditioned_rig(const Rig& rig, double* max_corrected = nullptr);

// `rig` must already be conditioned (conditioned_rig).
Prepared prepare(const Rig& rig, const BoneMap& map);

}  // namespace motionclr::retarget
