// The HumanML3D 22-joint skeleton (t2m) that MotionCLR's 263-d features describe (spec 4.4).
#pragma once
#include <array>

#include "motionclr/motion.h"  // kNumJoints, kFeatureDim, kFps, kJointNames, kParents

namespace motionclr::motion {

// Feature slices (spec 4.1), as [begin, end) column ranges of a [T, 263] feature matrix.
constexpr int kRootYawVel = 0;      // 1 value: half the yaw increment, rad/frame
constexpr int kRootVelXZ = 1;       // 2 values
constexpr int kRootHeight = 3;      // 1 value
constexpr int kRicBegin = 4;        // 63 values: joints 1..21, root-relative, facing +Z
constexpr int kRotBegin = 67;       // 126 values: joints 1..21, continuous 6-D rotations
constexpr int kVelBegin = 193;      // 66 values: joints 0..21 velocities in the facing frame
constexpr int kContactBegin = 259;  // 4 values: L ankle, L foot, R ankle, R foot

// t2m_raw_offsets: unit rest direction of each bone (joint minus parent) in HumanML3D.
extern const std::array<std::array<double, 3>, kNumJoints> kRawOffsets;
// Target skeleton of the dataset (the bone offsets every clip is retargeted to in
// process_file): kRawOffsets[j] * bone length. HumanML3D takes the lengths from clip 000021;
// these were measured on new_joints/000000.npy frame 0, whose bones already have those
// target lengths (the two golden clips agree to 2e-6 m; see test_motion.cpp).
extern const std::array<std::array<double, 3>, kNumJoints> kTargetOffsets;

// The five kinematic chains of t2m_kinematic_chain (each starts at its root joint).
struct Chain {
  int length;
  std::array<int, 6> joints;
};
extern const std::array<Chain, 5> kKinematicChains;

// Joints used by the preprocessing (spec 4.4).
constexpr int kFootLeft[2] = {7, 10};   // fid_l: ankle, foot
constexpr int kFootRight[2] = {8, 11};  // fid_r
// face_joint_indx = [r_hip, l_hip, r_shoulder, l_shoulder] as process_file unpacks it.
constexpr int kFaceRightHip = 2, kFaceLeftHip = 1, kFaceRightShoulder = 17, kFaceLeftShoulder = 16;

}  // namespace motionclr::motion
