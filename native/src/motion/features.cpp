#include "motion/features.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "motion/filter.h"
#include "motion/quat.h"
#include "motionclr/error.h"

namespace motionclr::motion {

namespace {

using Pose = std::array<V3, kNumJoints>;
using Rots = std::array<Quat, kNumJoints>;

V3 raw_offset(int j) { return V3(kRawOffsets[j][0], kRawOffsets[j][1], kRawOffsets[j][2]); }
V3 target_offset(int j) {
  return V3(kTargetOffsets[j][0], kTargetOffsets[j][1], kTargetOffsets[j][2]);
}

std::vector<Pose> to_poses(const Mat& joints) {
  std::vector<Pose> P(static_cast<size_t>(joints.rows()));
  for (Eigen::Index t = 0; t < joints.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j)
      P[static_cast<size_t>(t)][j] =
          V3(joints(t, 3 * j), joints(t, 3 * j + 1), joints(t, 3 * j + 2));
  return P;
}

// HumanML3D's Skeleton.inverse_kinematics_np. The facing direction comes from the hips and
// shoulders with face_joint_indx unpacked as (l_hip, r_hip, ...) = (2, 1, ...), the reverse of
// process_file, so the hip "across" vector points opposite to the shoulder one before they are
// summed. That quirk is baked into every released feature file, so it is kept. Each chain,
// the arm chains starting at joint 9 included, starts from the root rotation.
std::vector<Rots> inverse_kinematics(const std::vector<Pose>& P, bool smooth_forward) {
  const size_t T = P.size();
  std::vector<double> fwd(3 * T);
  for (size_t t = 0; t < T; ++t) {
    const Pose& p = P[t];
    V3 across = (p[1] - p[2]) + (p[kFaceRightShoulder] - p[kFaceLeftShoulder]);
    across.normalize();
    const V3 f = V3::UnitY().cross(across);
    for (int c = 0; c < 3; ++c) fwd[3 * t + static_cast<size_t>(c)] = f[c];
  }
  if (smooth_forward) {
    std::vector<double> sm(3 * T);
    for (int c = 0; c < 3; ++c)
      gaussian_filter1d_nearest(fwd.data() + c, sm.data() + c, T, 3, 20.0);
    fwd.swap(sm);
  }
  std::vector<Rots> Q(T);
  for (size_t t = 0; t < T; ++t) {
    V3 f(fwd[3 * t], fwd[3 * t + 1], fwd[3 * t + 2]);
    f.normalize();
    // Frame 0's root rotation is forced to identity (the clip was already turned to face +Z).
    const Quat root = t == 0 ? Quat{} : qbetween(f, V3::UnitZ());
    Q[t][0] = root;
    for (const Chain& ch : kKinematicChains) {
      Quat R = root;
      for (int k = 0; k + 1 < ch.length; ++k) {
        const int a = ch.joints[static_cast<size_t>(k)], b = ch.joints[static_cast<size_t>(k) + 1];
        V3 v = P[t][b] - P[t][a];
        v.normalize();
        const Quat local = qmul(qinv(R), qbetween(raw_offset(b), v));
        Q[t][b] = local;
        R = qmul(R, local);
      }
    }
  }
  return Q;
}

// Skeleton.forward_kinematics_np with the root rotation applied.
Pose forward_kinematics(const Rots& q, const V3& root, const std::array<V3, kNumJoints>& offsets) {
  Pose J;
  J[0] = root;
  for (const Chain& ch : kKinematicChains) {
    Quat R = q[0];
    for (int k = 1; k < ch.length; ++k) {
      const int a = ch.joints[static_cast<size_t>(k) - 1], b = ch.joints[static_cast<size_t>(k)];
      R = qmul(R, q[b]);
      J[b] = qrot(R, offsets[b]) + J[a];
    }
  }
  return J;
}

void check_finite(const Mat& m, const char* what) {
  if (!m.allFinite()) throw Error(std::string(what) + ": input contains NaN or infinite values");
}

}  // namespace

Mat recover_from_ric(const Mat& f) {
  if (f.cols() != kFeatureDim)
    throw Error("recover_from_ric: features must be [T, 263], got [" + std::to_string(f.rows()) +
                ", " + std::to_string(f.cols()) + "]");
  const Eigen::Index T = f.rows();
  Mat out(T, 3 * kNumJoints);
  double angle = 0.0;  // yaw/2, accumulated from the previous frames' feature 0
  V3 root(0, 0, 0);    // XZ integrated in the world frame
  for (Eigen::Index t = 0; t < T; ++t) {
    if (t > 0) angle += f(t - 1, kRootYawVel);
    // r_t = (cos a, 0, sin a, 0); its inverse takes facing-frame vectors back to the world.
    const Quat rinv = qinv(Quat{std::cos(angle), 0.0, std::sin(angle), 0.0});
    if (t > 0) root += qrot(rinv, V3(f(t - 1, kRootVelXZ), 0.0, f(t - 1, kRootVelXZ + 1)));
    const double y = f(t, kRootHeight);
    out(t, 0) = static_cast<float>(root.x());
    out(t, 1) = static_cast<float>(y);
    out(t, 2) = static_cast<float>(root.z());
    for (int j = 1; j < kNumJoints; ++j) {
      const Eigen::Index c = kRicBegin + 3 * (j - 1);
      const V3 p = qrot(rinv, V3(f(t, c), f(t, c + 1), f(t, c + 2)));
      out(t, 3 * j) = static_cast<float>(p.x() + root.x());
      out(t, 3 * j + 1) = static_cast<float>(p.y());  // heights are stored absolute
      out(t, 3 * j + 2) = static_cast<float>(p.z() + root.z());
    }
  }
  return out;
}

Mat joints_to_features(const Mat& joints, double feet_threshold) {
  if (joints.cols() != 3 * kNumJoints || joints.rows() < 2)
    throw Error("joints_to_features: joints must be [T, 66] with T >= 2, got [" +
                std::to_string(joints.rows()) + ", " + std::to_string(joints.cols()) + "]");
  check_finite(joints, "joints_to_features");
  std::vector<Pose> P = to_poses(joints);
  const size_t T = P.size();

  // 1. uniform_skeleton: keep every bone direction, give it the target length, and scale the
  //    root trajectory by the ratio of right-leg lengths (knee + shin) measured on frame 0.
  {
    std::array<V3, kNumJoints> tgt;
    for (int j = 0; j < kNumJoints; ++j) tgt[j] = target_offset(j);
    auto max_abs = [](const V3& v) { return v.cwiseAbs().maxCoeff(); };
    // Source offsets are length * raw direction, so their largest |component| is the length.
    const double src_leg = (P[0][5] - P[0][2]).norm() + (P[0][8] - P[0][5]).norm();
    const double tgt_leg = max_abs(tgt[5]) + max_abs(tgt[8]);
    if (!(src_leg > 0.0))
      throw Error("joints_to_features: degenerate skeleton (zero leg length in frame 0)");
    const double scale = tgt_leg / src_leg;
    const std::vector<Rots> q = inverse_kinematics(P, false);
    for (size_t t = 0; t < T; ++t) P[t] = forward_kinematics(q[t], P[t][0] * scale, tgt);
  }
  // 2. Floor: lowest joint over the clip at y = 0.
  double floor_y = P[0][0].y();
  for (const Pose& p : P)
    for (const V3& v : p) floor_y = std::min(floor_y, v.y());
  for (Pose& p : P)
    for (V3& v : p) v.y() -= floor_y;
  // 3. Frame 0's root to the XZ origin, then turn the clip so frame 0 faces +Z (here the
  //    across vector uses process_file's (r_hip, l_hip) = (2, 1) order: no quirk).
  const Pose init = P[0];
  const V3 origin(init[0].x(), 0.0, init[0].z());
  V3 across = (init[kFaceRightHip] - init[kFaceLeftHip]) +
              (init[kFaceRightShoulder] - init[kFaceLeftShoulder]);
  across.normalize();
  V3 forward_init = V3::UnitY().cross(across);
  forward_init.normalize();
  const Quat face = qbetween(forward_init, V3::UnitZ());
  for (Pose& p : P)
    for (V3& v : p) v = qrot(face, v - origin);
  const std::vector<Pose>& G = P;  // global positions from here on

  Mat out(static_cast<Eigen::Index>(T - 1), kFeatureDim);
  // 4. Foot contacts: squared displacement to the next frame below the threshold.
  for (size_t t = 0; t + 1 < T; ++t) {
    const auto r = static_cast<Eigen::Index>(t);
    const int feet[4] = {kFootLeft[0], kFootLeft[1], kFootRight[0], kFootRight[1]};
    for (int k = 0; k < 4; ++k)
      out(r, kContactBegin + k) =
          (G[t + 1][feet[k]] - G[t][feet[k]]).squaredNorm() < feet_threshold ? 1.0f : 0.0f;
  }
  // 5. IK with a smoothed facing direction; the root rotation r_t turns the world into the
  //    body's facing frame.
  const std::vector<Rots> Q = inverse_kinematics(G, true);
  for (size_t t = 0; t + 1 < T; ++t) {
    const auto r = static_cast<Eigen::Index>(t);
    const Quat& rt = Q[t][0];
    const Quat& rn = Q[t + 1][0];
    // Root: yaw velocity as arcsin of the relative rotation's y (half the yaw increment),
    // XZ velocity in the next frame's facing frame, and height.
    const Quat rv = qmul(rn, qinv(rt));
    out(r, kRootYawVel) = static_cast<float>(std::asin(std::clamp(rv.y, -1.0, 1.0)));
    const V3 vel = qrot(rn, G[t + 1][0] - G[t][0]);
    out(r, kRootVelXZ) = static_cast<float>(vel.x());
    out(r, kRootVelXZ + 1) = static_cast<float>(vel.z());
    out(r, kRootHeight) = static_cast<float>(G[t][0].y());
    // RIC: positions relative to the root's XZ, in the facing frame (Y stays absolute since
    // r_t is a pure yaw).
    const V3 rxz(G[t][0].x(), 0.0, G[t][0].z());
    for (int j = 1; j < kNumJoints; ++j) {
      const V3 p = qrot(rt, G[t][j] - rxz);
      for (int c = 0; c < 3; ++c) out(r, kRicBegin + 3 * (j - 1) + c) = static_cast<float>(p[c]);
    }
    // Continuous 6-D rotations: the first two columns of each local rotation matrix.
    for (int j = 1; j < kNumJoints; ++j) {
      const M3 m = qmatrix(Q[t][j]);
      const Eigen::Index c = kRotBegin + 6 * (j - 1);
      for (int k = 0; k < 3; ++k) {
        out(r, c + k) = static_cast<float>(m(k, 0));
        out(r, c + 3 + k) = static_cast<float>(m(k, 1));
      }
    }
    // Local velocities of all joints in the current facing frame.
    for (int j = 0; j < kNumJoints; ++j) {
      const V3 v = qrot(rt, G[t + 1][j] - G[t][j]);
      for (int c = 0; c < 3; ++c) out(r, kVelBegin + 3 * j + c) = static_cast<float>(v[c]);
    }
  }
  return out;
}

Mat joints_matrix(const Tensor& j) {
  const bool ok3 = j.shape.size() == 3 && j.shape[1] == kNumJoints && j.shape[2] == 3;
  const bool ok2 = j.shape.size() == 2 && j.shape[1] == 3 * kNumJoints;
  if (!ok3 && !ok2) {
    std::string s;
    for (size_t i = 0; i < j.shape.size(); ++i) s += (i ? ", " : "") + std::to_string(j.shape[i]);
    throw Error("joints must be [T, 22, 3] or [T, 66], got [" + s + "]");
  }
  if (static_cast<int64_t>(j.data.size()) != j.numel())
    throw Error("joints tensor: data size does not match its shape");
  Mat m(static_cast<Eigen::Index>(j.shape[0]), 3 * kNumJoints);
  std::copy(j.data.begin(), j.data.end(), m.data());
  return m;
}

Mat features_matrix(const Tensor& f) {
  if (f.shape.size() != 2 || f.shape[1] != kFeatureDim) throw Error("features must be [T, 263]");
  if (static_cast<int64_t>(f.data.size()) != f.numel())
    throw Error("features tensor: data size does not match its shape");
  Mat m(static_cast<Eigen::Index>(f.shape[0]), kFeatureDim);
  std::copy(f.data.begin(), f.data.end(), m.data());
  return m;
}

}  // namespace motionclr::motion
