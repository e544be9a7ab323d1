#include "motion/skeleton.h"

namespace motionclr::motion {

const std::array<const char*, kNumJoints> kJointNames = {
    "pelvis",     "left_hip",      "right_hip",      "spine_1",       "left_knee",
    "right_knee", "spine_2",       "left_ankle",     "right_ankle",   "spine_3",
    "left_foot",  "right_foot",    "neck",           "left_clavicle", "right_clavicle",
    "head",       "left_shoulder", "right_shoulder", "left_elbow",    "right_elbow",
    "left_wrist", "right_wrist"};

const std::array<int, kNumJoints> kParents = {-1, 0, 0, 0, 1,  2,  3,  4,  5,  6,  7,
                                              8,  9, 9, 9, 12, 13, 14, 16, 17, 18, 19};

const std::array<std::array<double, 3>, kNumJoints> kRawOffsets = {{
    {0, 0, 0},  {1, 0, 0},  {-1, 0, 0}, {0, 1, 0},  {0, -1, 0}, {0, -1, 0}, {0, 1, 0},  {0, -1, 0},
    {0, -1, 0}, {0, 1, 0},  {0, 0, 1},  {0, 0, 1},  {0, 1, 0},  {1, 0, 0},  {-1, 0, 0}, {0, 0, 1},
    {0, -1, 0}, {0, -1, 0}, {0, -1, 0}, {0, -1, 0}, {0, -1, 0}, {0, -1, 0},
}};

// Bone lengths measured on ../shared/data/humanml3d/new_joints/000000.npy, frame 0
// (|joint - parent| in float64 from the float32 file), times the kRawOffsets directions.
const std::array<std::array<double, 3>, kNumJoints> kTargetOffsets = {{
    {0, 0, 0},             // pelvis
    {0.103073993, 0, 0},   // left_hip
    {-0.109883382, 0, 0},  // right_hip
    {0, 0.131568207, 0},   // spine_1
    {0, -0.393623198, 0},  // left_knee
    {0, -0.39018823, 0},   // right_knee
    {0, 0.143190218, 0},   // spine_2
    {0, -0.432432992, 0},  // left_ankle
    {0, -0.425643411, 0},  // right_ankle
    {0, 0.0573647736, 0},  // spine_3
    {0, 0, 0.143381826},   // left_foot
    {0, 0, 0.149419084},   // right_foot
    {0, 0.21936005, 0},    // neck
    {0.137486828, 0, 0},   // left_clavicle
    {-0.143382786, 0, 0},  // right_clavicle
    {0, 0, 0.103039239},   // head
    {0, -0.131614023, 0},  // left_shoulder
    {0, -0.122984364, 0},  // right_shoulder
    {0, -0.256839929, 0},  // left_elbow
    {0, -0.263091867, 0},  // right_elbow
    {0, -0.266011768, 0},  // left_wrist
    {0, -0.269876369, 0},  // right_wrist
}};

const std::array<Chain, 5> kKinematicChains = {{
    {5, {0, 2, 5, 8, 11, -1}},     // right leg
    {5, {0, 1, 4, 7, 10, -1}},     // left leg
    {6, {0, 3, 6, 9, 12, 15}},     // spine / head
    {5, {9, 14, 17, 19, 21, -1}},  // right arm
    {5, {9, 13, 16, 18, 20, -1}},  // left arm
}};

}  // namespace motionclr::motion
