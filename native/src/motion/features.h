// HumanML3D 263-d motion features <-> 22 joint positions (spec 4.1, 4.3); the conversions are
// declared in motionclr/motion.h. All arithmetic is in double; inputs and outputs are float.
#pragma once
#include "core/tensor.h"
#include "motion/skeleton.h"
#include "motionclr/motion.h"

namespace motionclr::motion {

// recover_from_ric and joints_to_features: motionclr/motion.h.

// Accepts a [T, 22, 3] or [T, 66] tensor (e.g. from read_npy) and returns joints [T, 66].
Mat joints_matrix(const Tensor& joints);
// Accepts a [T, 263] tensor and returns it as a matrix.
Mat features_matrix(const Tensor& features);

}  // namespace motionclr::motion
