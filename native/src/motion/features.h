// HumanML3D 263-d motion features <-> 22 joint positions (spec 4.1, 4.3).
//
// Joint matrices are [T, 66]: row t holds joints 0..21 as x, y, z (the row-major view of a
// new_joints [T, 22, 3] array). Units are metres, Y up, the figure initially facing +Z.
// All arithmetic is in double; inputs and outputs are float.
#pragma once
#include "core/tensor.h"
#include "motion/skeleton.h"

namespace motionclr::motion {

// recover_from_ric: features [T, 263] -> joints [T, 66]. Uses only the root (0..3) and RIC
// (4..66) slices, integrating the root yaw and XZ velocity from frame 0 (facing +Z at the
// origin). Throws motionclr::Error if the matrix is not [T, 263].
Mat recover_from_ric(const Mat& features);

// HumanML3D's process_file: joints [T, 66] (T >= 2) -> features [T-1, 263]. Steps: retarget
// to kTargetOffsets (uniform_skeleton, scaled by leg length), put the lowest joint on the
// floor, move frame 0's root to the XZ origin and turn it to face +Z, detect foot contacts
// (squared displacement < feet_threshold), solve HumanML3D's IK (including its hip-order quirk
// and identity root at frame 0) with the facing direction smoothed by a Gaussian (sigma 20,
// mode nearest), then assemble root velocities, RIC positions, 6-D rotations and local
// velocities. Throws motionclr::Error on bad shapes or non-finite input.
Mat joints_to_features(const Mat& joints, double feet_threshold = kFootContactThreshold);

// Accepts a [T, 22, 3] or [T, 66] tensor (e.g. from read_npy) and returns joints [T, 66].
Mat joints_matrix(const Tensor& joints);
// Accepts a [T, 263] tensor and returns it as a matrix.
Mat features_matrix(const Tensor& features);

}  // namespace motionclr::motion
