#include "motion/export.h"

#include <Eigen/SVD>
#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <vector>

#include "core/atomic_file.h"
#include "motion/npy.h"
#include "motion/quat.h"
#include "motionclr/error.h"

namespace motionclr::motion {

namespace {

constexpr double kPi = 3.14159265358979323846;

void check_joints(const Mat& joints, const char* what) {
  if (joints.cols() != 3 * kNumJoints || joints.rows() < 1)
    throw Error(std::string(what) + ": joints must be [T, 66] with T >= 1, got [" +
                std::to_string(joints.rows()) + ", " + std::to_string(joints.cols()) + "]");
  if (!joints.allFinite())
    throw Error(std::string(what) + ": joints contain NaN or infinite values");
}

// Through a temporary file and a rename: the previous take survives a failed or killed write.
void write_text(const std::string& path, const std::string& text) { write_file_atomic(path, text); }

// Fixed-point text with 6 decimals built from integers, so the output never depends on the
// C locale (a host application may have set a comma as decimal separator).
void append_fixed(std::string& out, double v) {
  const long long r = std::llround(v * 1e6);
  const unsigned long long a = static_cast<unsigned long long>(r < 0 ? -r : r);
  if (r < 0) out += '-';
  out += std::to_string(a / 1000000ull);
  out += '.';
  const std::string frac = std::to_string(a % 1000000ull);
  out.append(6 - frac.size(), '0');
  out += frac;
}

V3 joint(const Mat& m, Eigen::Index t, int j) {
  return V3(m(t, 3 * j), m(t, 3 * j + 1), m(t, 3 * j + 2));
}

std::array<std::vector<int>, kNumJoints> children_of() {
  std::array<std::vector<int>, kNumJoints> ch;
  for (int j = 1; j < kNumJoints; ++j) ch[static_cast<size_t>(kParents[j])].push_back(j);
  return ch;
}

// Rotation R minimising sum |R a_k - b_k|^2 (Kabsch), proper (det +1).
M3 best_fit_rotation(const std::vector<V3>& a, const std::vector<V3>& b) {
  M3 H = M3::Zero();
  for (size_t k = 0; k < a.size(); ++k) H += a[k] * b[k].transpose();
  Eigen::JacobiSVD<M3> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const M3& U = svd.matrixU();
  const M3& V = svd.matrixV();
  M3 D = M3::Identity();
  if ((V * U.transpose()).determinant() < 0) D(2, 2) = -1;
  return V * D * U.transpose();
}

// ZYX decomposition R = Rz(z) Ry(y) Rx(x) (BVH channels "Zrotation Yrotation Xrotation").
V3 euler_zyx(const M3& R) {
  const double cy = std::hypot(R(0, 0), R(1, 0));
  const double y = std::atan2(-R(2, 0), cy);
  if (cy > 1e-9) return V3(std::atan2(R(1, 0), R(0, 0)), y, std::atan2(R(2, 1), R(2, 2)));
  // Gimbal lock (y = +-90 deg): only z - x (or z + x) is defined; put it all in z.
  return V3(std::atan2(-R(0, 1), R(1, 1)), y, 0.0);
}

double unwrap_near(double a, double ref) {
  return a - 2.0 * kPi * std::round((a - ref) / (2.0 * kPi));
}

// Of the two ZYX solutions (z, y, x) and (z + pi, pi - y, x + pi), each shifted by whole turns,
// picks the one closest to the previous frame so curves do not jump by 360 degrees.
V3 continuous_euler(const V3& e, const V3* prev) {
  if (!prev) return e;
  const V3 alt(e[0] + kPi, kPi - e[1], e[2] + kPi);
  V3 best;
  double best_d = 1e300;
  for (const V3& c : {e, alt}) {
    V3 u(unwrap_near(c[0], (*prev)[0]), unwrap_near(c[1], (*prev)[1]),
         unwrap_near(c[2], (*prev)[2]));
    const double d = (u - *prev).squaredNorm();
    if (d < best_d) {
      best_d = d;
      best = u;
    }
  }
  return best;
}

}  // namespace

Tensor joints_tensor(const Mat& joints) {
  check_joints(joints, "joints_tensor");
  Tensor t;
  t.shape = {joints.rows(), kNumJoints, 3};
  t.data.assign(joints.data(), joints.data() + joints.size());
  return t;
}

void write_joints_npy(const std::string& path, const Mat& joints) {
  write_npy(path, joints_tensor(joints));
}

std::string joints_to_json(const Mat& joints, double fps) {
  check_joints(joints, "joints_to_json");
  // A json type whose numbers are float: nlohmann then prints the shortest text that reads
  // back as the same float (7-9 digits instead of 17), locale-independently.
  using FJson = nlohmann::basic_json<std::map, std::vector, std::string, bool, std::int64_t,
                                     std::uint64_t, float>;
  FJson frames = FJson::array();
  for (Eigen::Index t = 0; t < joints.rows(); ++t) {
    FJson fr = FJson::array();
    for (int j = 0; j < kNumJoints; ++j)
      fr.push_back({joints(t, 3 * j), joints(t, 3 * j + 1), joints(t, 3 * j + 2)});
    frames.push_back(std::move(fr));
  }
  FJson doc = FJson::object();
  doc["fps"] = (fps == std::floor(fps) && std::fabs(fps) < 1e9)
                   ? FJson(static_cast<std::int64_t>(fps))
                   : FJson(static_cast<float>(fps));
  doc["joints"] = std::move(frames);
  FJson names = FJson::array(), parents = FJson::array();
  for (int j = 0; j < kNumJoints; ++j) {
    names.push_back(kJointNames[static_cast<size_t>(j)]);
    parents.push_back(kParents[static_cast<size_t>(j)]);
  }
  doc["joint_names"] = std::move(names);
  doc["parents"] = std::move(parents);
  return doc.dump();
}

void write_joints_json(const std::string& path, const Mat& joints, double fps) {
  write_text(path, joints_to_json(joints, fps));
}

std::string joints_to_bvh(const Mat& joints, const BvhOptions& opt) {
  check_joints(joints, "joints_to_bvh");
  if (!(opt.fps > 0.0) || !std::isfinite(opt.fps))
    throw Error("joints_to_bvh: fps must be positive");
  const Eigen::Index T = joints.rows();
  const auto children = children_of();

  // Rest offsets (bone = joint minus parent, in the parent's frame at rest).
  std::array<V3, kNumJoints> off;
  for (int j = 0; j < kNumJoints; ++j)
    off[j] = V3(kTargetOffsets[j][0], kTargetOffsets[j][1], kTargetOffsets[j][2]);
  if (opt.fit_branch_rest_to_motion) {
    for (int b = 0; b < kNumJoints; ++b) {
      const auto& ch = children[static_cast<size_t>(b)];
      if (ch.size() < 2) continue;
      std::vector<V3> rest, sum(ch.size(), V3::Zero());
      for (int c : ch) rest.push_back(off[c]);
      bool any = false;
      for (Eigen::Index t = 0; t < T; ++t) {
        std::vector<V3> d;
        for (int c : ch) d.push_back(joint(joints, t, c) - joint(joints, t, b));
        // Express this frame's child bones in the frame that best aligns the T-pose with
        // them; averaging over frames smooths out non-rigid noise of generated motions.
        const M3 R = best_fit_rotation(rest, d);
        for (size_t k = 0; k < ch.size(); ++k) sum[k] += R.transpose() * d[k];
        any = true;
      }
      if (!any) continue;
      for (size_t k = 0; k < ch.size(); ++k) {
        const double n = sum[k].norm();
        if (n > 1e-12) off[ch[k]] = sum[k] / n * off[ch[k]].norm();
      }
    }
  }

  // Depth-first joint order of the hierarchy; MOTION columns follow it.
  std::vector<int> order;
  std::string hier = "HIERARCHY\n";
  std::function<void(int, int)> emit = [&](int j, int depth) {
    const std::string ind(static_cast<size_t>(depth) * 2, ' ');
    order.push_back(j);
    hier += ind + (j == 0 ? "ROOT " : "JOINT ") + kJointNames[static_cast<size_t>(j)] + "\n" + ind +
            "{\n";
    hier += ind + "  OFFSET ";
    const V3 o = j == 0 ? V3::Zero() : off[j];
    for (int c = 0; c < 3; ++c) {
      append_fixed(hier, o[c]);
      hier += c < 2 ? " " : "\n";
    }
    hier +=
        ind + (j == 0 ? "  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
                      : "  CHANNELS 3 Zrotation Yrotation Xrotation\n");
    const auto& ch = children[static_cast<size_t>(j)];
    if (ch.empty()) {
      // End Site half a bone further along the rest direction, so importers draw the last bone.
      hier += ind + "  End Site\n" + ind + "  {\n" + ind + "    OFFSET ";
      const V3 e = 0.5 * off[j];
      for (int c = 0; c < 3; ++c) {
        append_fixed(hier, e[c]);
        hier += c < 2 ? " " : "\n";
      }
      hier += ind + "  }\n";
    }
    for (int c : ch) emit(c, depth + 1);
    hier += ind + "}\n";
  };
  emit(0, 0);

  std::string motion = "MOTION\nFrames: " + std::to_string(T) + "\nFrame Time: ";
  append_fixed(motion, 1.0 / opt.fps);
  motion += "\n";

  std::array<V3, kNumJoints> prev_euler;
  for (Eigen::Index t = 0; t < T; ++t) {
    std::array<M3, kNumJoints> G, L;  // global and local rotations
    for (int j : order) {
      const M3 Gp = j == 0 ? M3::Identity() : G[static_cast<size_t>(kParents[j])];
      const auto& ch = children[static_cast<size_t>(j)];
      if (ch.empty()) {
        L[j] = M3::Identity();
      } else if (ch.size() == 1) {
        const int c = ch[0];
        const V3 d = Gp.transpose() * (joint(joints, t, c) - joint(joints, t, j));
        L[j] = qmatrix(qbetween(off[c], d));
      } else {
        std::vector<V3> a, b;
        for (int c : ch) {
          a.push_back(off[c]);
          b.push_back(joint(joints, t, c) - joint(joints, t, j));
        }
        L[j] = Gp.transpose() * best_fit_rotation(a, b);
      }
      G[j] = Gp * L[j];
    }
    bool first = true;
    for (int j : order) {
      if (j == 0) {
        const V3 p = joint(joints, t, 0);
        for (int c = 0; c < 3; ++c) {
          if (!first) motion += ' ';
          append_fixed(motion, p[c]);
          first = false;
        }
      }
      const V3 e = continuous_euler(euler_zyx(L[j]), t > 0 ? &prev_euler[j] : nullptr);
      prev_euler[j] = e;
      for (int c = 0; c < 3; ++c) {
        motion += ' ';
        append_fixed(motion, e[c] * (180.0 / kPi));
      }
    }
    motion += '\n';
  }
  return hier + motion;
}

void write_bvh(const std::string& path, const Mat& joints, const BvhOptions& options) {
  write_text(path, joints_to_bvh(joints, options));
}

}  // namespace motionclr::motion
