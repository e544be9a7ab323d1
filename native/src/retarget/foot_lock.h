// Internal: contact detection on the source, pinning and two-bone IK on the target's legs, and
// the foot-skate metric before and after.
#pragma once
#include <array>
#include <vector>

#include "retarget/prepared.h"

namespace motionclr::retarget {

// One frame of the solve: armature-space rotation (rest -> pose) and position of every usable
// joint.
struct JointPose {
  std::array<Eigen::Matrix3d, kJoints> G;
  std::array<Eigen::Vector3d, kJoints> pos;
};

struct FootLockInput {
  const Mat& joints;  // source, HumanML3D
  const Prepared& prep;
  const Options& opt;
  const Eigen::Matrix4d& object_matrix;
  const std::vector<double>& object_offset;  // [frames, 3] world
  double source_floor, target_floor, scale;
};

struct FootLockReport {
  bool applied = false;
  double skate_source = 0, skate_before = 0, skate_after = 0;
  std::vector<char> contacts;  // [frames, 2]
  // Angle between the locked and the generated thigh / shin directions (degrees): the mean over
  // every leg bone and frame, and the largest.
  double leg_change_mean_deg = 0, leg_change_max_deg = 0;
  int frames_limited = 0;  // leg-frames whose pin was cut short by Options::lock_max_leg_change
};

// Updates the hip and knee rotations (and the knee, ankle and toe positions) of `poses` in place.
FootLockReport lock_feet(const FootLockInput& in, std::vector<JointPose>& poses);

}  // namespace motionclr::retarget
