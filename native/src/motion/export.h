// Writers for generated motions (declared in motionclr/motion.h), and the internal tensor form.
#pragma once
#include <string>

#include "core/tensor.h"
#include "motion/skeleton.h"
#include "motionclr/motion.h"

namespace motionclr::motion {

Tensor joints_tensor(const Mat& joints);  // [T, 22, 3]

}  // namespace motionclr::motion
