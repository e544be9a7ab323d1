// Motion representation: .npy I/O, HumanML3D features <-> joints against the golden dataset
// files in ../shared/data/humanml3d, filters, and the JSON/BVH writers (the BVH is parsed
// back here and replayed with its own forward kinematics).
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "diffusion/rng.h"
#include "motion/export.h"
#include "motion/features.h"
#include "motion/filter.h"
#include "motion/npy.h"
#include "motion/skeleton.h"
#include "motionclr/error.h"

using namespace motionclr;
using namespace motionclr::motion;

namespace {

const std::string kData = std::string(MOTIONCLR_SOURCE_DIR) + "/../shared/data/humanml3d";

bool have_data() {
  return std::ifstream(kData + "/new_joints/000000.npy", std::ios::binary).good();
}

#define REQUIRE_DATA()                                               \
  if (!have_data())                                                  \
  GTEST_SKIP() << "HumanML3D golden files not found under " << kData \
               << " (expects new_joints/ and new_joint_vecs/ 000000.npy, 012314.npy)"

Mat load_mat(const std::string& rel, int cols) {
  const NpyArray a = read_npy(kData + "/" + rel);
  Mat m(static_cast<Eigen::Index>(a.shape.at(0)), cols);
  if (a.numel() != m.size()) throw Error(rel + ": unexpected shape");
  for (Eigen::Index i = 0; i < m.size(); ++i)
    m.data()[i] = static_cast<float>(a.data[static_cast<size_t>(i)]);
  return m;
}

double max_abs_diff(const Mat& a, const Mat& b, Eigen::Index r0, Eigen::Index r1, Eigen::Index c0,
                    Eigen::Index c1) {
  double e = 0;
  for (Eigen::Index r = r0; r < r1; ++r)
    for (Eigen::Index c = c0; c < c1; ++c)
      e = std::max(e, std::fabs(static_cast<double>(a(r, c)) - b(r, c)));
  return e;
}

const char* kClips[] = {"000000", "012314"};

struct Slice {
  const char* name;
  int begin, end;
};
const Slice kSlices[] = {{"root yaw vel", 0, 1}, {"root xz vel", 1, 3}, {"root height", 3, 4},
                         {"ric", 4, 67},         {"rot6d", 67, 193},    {"local vel", 193, 259},
                         {"contacts", 259, 263}};

using V3 = Eigen::Vector3d;
using M3 = Eigen::Matrix3d;

// ---- a small BVH reader + forward kinematics, independent of the writer ----
struct BvhJoint {
  std::string name;
  int parent;
  V3 offset;
  std::vector<std::string> channels;
};
struct Bvh {
  std::vector<BvhJoint> joints;
  int frames = 0;
  double frame_time = 0;
  std::vector<std::vector<double>> motion;
};

Bvh parse_bvh(const std::string& text) {
  std::istringstream in(text);
  Bvh b;
  std::string tok;
  std::vector<int> stack;
  int pending = -1;
  bool in_end = false;
  in >> tok;
  if (tok != "HIERARCHY") throw Error("bvh: no HIERARCHY");
  while (in >> tok) {
    if (tok == "ROOT" || tok == "JOINT") {
      BvhJoint j;
      in >> j.name;
      j.parent = stack.empty() ? -1 : stack.back();
      b.joints.push_back(j);
      pending = static_cast<int>(b.joints.size()) - 1;
    } else if (tok == "End") {
      in >> tok;  // Site
      in_end = true;
    } else if (tok == "{") {
      if (in_end) continue;
      stack.push_back(pending);
    } else if (tok == "}") {
      if (in_end) {
        in_end = false;
        continue;
      }
      stack.pop_back();
    } else if (tok == "OFFSET") {
      V3 o;
      in >> o.x() >> o.y() >> o.z();
      if (!in_end) b.joints[static_cast<size_t>(stack.back())].offset = o;
    } else if (tok == "CHANNELS") {
      int n;
      in >> n;
      auto& ch = b.joints[static_cast<size_t>(stack.back())].channels;
      for (int i = 0; i < n; ++i) {
        in >> tok;
        ch.push_back(tok);
      }
    } else if (tok == "MOTION") {
      in >> tok >> b.frames;             // Frames:
      in >> tok >> tok >> b.frame_time;  // Frame Time:
      size_t nch = 0;
      for (auto& j : b.joints) nch += j.channels.size();
      for (int f = 0; f < b.frames; ++f) {
        std::vector<double> row(nch);
        for (double& v : row) in >> v;
        b.motion.push_back(row);
      }
      break;
    }
  }
  return b;
}

M3 axis_rot(char axis, double deg) {
  const double a = deg * 3.14159265358979323846 / 180.0;
  const V3 ax = axis == 'X' ? V3::UnitX() : axis == 'Y' ? V3::UnitY() : V3::UnitZ();
  return Eigen::AngleAxisd(a, ax).toRotationMatrix();
}

// Positions [T, 66] in BVH joint order mapped back to HumanML3D order by name.
Mat bvh_fk(const Bvh& b) {
  Mat out(b.frames, 3 * kNumJoints);
  std::map<std::string, int> idx;
  for (int j = 0; j < kNumJoints; ++j) idx[kJointNames[static_cast<size_t>(j)]] = j;
  for (int f = 0; f < b.frames; ++f) {
    std::vector<M3> G(b.joints.size());
    std::vector<V3> P(b.joints.size());
    size_t k = 0;
    for (size_t j = 0; j < b.joints.size(); ++j) {
      const auto& J = b.joints[j];
      V3 trans = V3::Zero();
      M3 R = M3::Identity();
      for (const auto& c : J.channels) {
        const double v = b.motion[static_cast<size_t>(f)][k++];
        if (c == "Xposition")
          trans.x() = v;
        else if (c == "Yposition")
          trans.y() = v;
        else if (c == "Zposition")
          trans.z() = v;
        else
          R = R * axis_rot(c[0], v);  // channel order = multiplication order
      }
      if (J.parent < 0) {
        P[j] = J.offset + trans;
        G[j] = R;
      } else {
        P[j] = P[static_cast<size_t>(J.parent)] + G[static_cast<size_t>(J.parent)] * J.offset;
        G[j] = G[static_cast<size_t>(J.parent)] * R;
      }
      const int h = idx.at(J.name);
      for (int c = 0; c < 3; ++c) out(f, 3 * h + c) = static_cast<float>(P[j][c]);
    }
  }
  return out;
}

// A bone-length-consistent motion: forward kinematics of the target skeleton (rest =
// kTargetOffsets) with smooth pseudo-random local rotations and a wandering root.
Mat synthetic_motion(int T, uint64_t seed) {
  diffusion::Rng rng(seed);
  std::vector<V3> axis(kNumJoints), phase(kNumJoints);
  for (int j = 0; j < kNumJoints; ++j) {
    axis[j] = V3(rng.normal(), rng.normal(), rng.normal()).normalized();
    phase[j] = V3(rng.uniform(), rng.uniform(), rng.uniform()) * 6.28;
  }
  Mat out(T, 3 * kNumJoints);
  for (int t = 0; t < T; ++t) {
    std::vector<M3> G(kNumJoints);
    std::vector<V3> P(kNumJoints);
    for (int j = 0; j < kNumJoints; ++j) {
      // Large range (up to ~+-150 deg) to exercise Euler continuity and near-gimbal poses.
      const double ang = (j == 0 ? 2.6 : 1.2) * std::sin(0.07 * t + phase[j][0]) +
                         0.3 * std::sin(0.19 * t + phase[j][1]);
      const M3 L = Eigen::AngleAxisd(ang, axis[j]).toRotationMatrix();
      const V3 off(kTargetOffsets[j][0], kTargetOffsets[j][1], kTargetOffsets[j][2]);
      if (j == 0) {
        P[0] = V3(0.5 * std::sin(0.05 * t), 0.9 + 0.05 * std::sin(0.3 * t), 0.02 * t);
        G[0] = L;
      } else {
        const int p = kParents[j];
        P[j] = P[p] + G[p] * off;
        G[j] = G[p] * L;
      }
      for (int c = 0; c < 3; ++c) out(t, 3 * j + c) = static_cast<float>(P[j][c]);
    }
  }
  return out;
}

double max_err(const Mat& a, const Mat& b) { return max_abs_diff(a, b, 0, a.rows(), 0, a.cols()); }

}  // namespace

// ---------------------------------------------------------------- npy

TEST(MotionNpy, RoundTripFloat32AndFloat64) {
  const float f[6] = {1.5f, -2.0f, 3.25f, 0.0f, 1e-8f, -7.0f};
  const std::string b32 = npy_bytes(f, {2, 3});
  EXPECT_EQ(b32.size() % 64, 24u) << "header must be 64-aligned (24 data bytes follow)";
  NpyArray a = parse_npy(b32.data(), b32.size());
  EXPECT_EQ(a.shape, (std::vector<int64_t>{2, 3}));
  EXPECT_FALSE(a.float64);
  for (int i = 0; i < 6; ++i) EXPECT_EQ(a.data[static_cast<size_t>(i)], f[i]);
  const double d[3] = {0.1, -1e300, 2.0};
  const std::string b64 = npy_bytes(d, {3});
  a = parse_npy(b64.data(), b64.size());
  EXPECT_TRUE(a.float64);
  EXPECT_EQ(a.shape, (std::vector<int64_t>{3}));
  for (int i = 0; i < 3; ++i) EXPECT_EQ(a.data[static_cast<size_t>(i)], d[i]);
  const std::string b0 = npy_bytes(d, {0, 4});
  EXPECT_EQ(parse_npy(b0.data(), b0.size()).numel(), 0);
}

TEST(MotionNpy, RejectsMalformedFiles) {
  const float f[4] = {1, 2, 3, 4};
  const std::string good = npy_bytes(f, {4});
  auto bad = [](std::string s) { return [s] { parse_npy(s.data(), s.size(), "test.npy"); }; };
  EXPECT_THROW(bad("hello")(), Error);
  std::string s = good;
  s[1] = 'X';
  EXPECT_THROW(bad(s)(), Error);                                // magic
  EXPECT_THROW(bad(good.substr(0, good.size() - 1))(), Error);  // truncated data
  EXPECT_THROW(bad(good + "xxxx")(), Error);                    // trailing bytes
  EXPECT_THROW(bad(good.substr(0, 20))(), Error);               // truncated header
  auto with = [&](const std::string& from, const std::string& to) {
    std::string t = good;
    t.replace(t.find(from), from.size(), to);
    return t;
  };
  EXPECT_THROW(bad(with("<f4", ">f4"))(), Error);      // big-endian
  EXPECT_THROW(bad(with("<f4", "<i4"))(), Error);      // integer dtype
  EXPECT_THROW(bad(with("False", "True "))(), Error);  // Fortran order
  EXPECT_THROW(bad(with("(4,)", "(5,)"))(), Error);    // shape/data mismatch
  EXPECT_THROW(bad(with("'shape'", "'shope'"))(), Error);
  std::string v9 = good;
  v9[6] = 9;
  EXPECT_THROW(bad(v9)(), Error);
  try {
    bad(with("<f4", "<i4"))();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("test.npy"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("<i4"), std::string::npos);
  }
  EXPECT_THROW(read_npy("/nonexistent/dir/x.npy"), Error);
}

TEST(MotionNpy, ReadsNumpyWrittenGoldenFiles) {
  REQUIRE_DATA();
  const NpyArray j = read_npy(kData + "/new_joints/000000.npy");
  EXPECT_EQ(j.shape, (std::vector<int64_t>{116, 22, 3}));
  EXPECT_FALSE(j.float64);
  const NpyArray v = read_npy(kData + "/new_joint_vecs/000000.npy");
  EXPECT_EQ(v.shape, (std::vector<int64_t>{116, 263}));
  EXPECT_TRUE(v.float64);
  const NpyArray m = read_npy(kData + "/Mean.npy");
  EXPECT_EQ(m.numel(), 263);
}

// ---------------------------------------------------------------- skeleton / features

TEST(MotionSkeleton, TargetOffsetsMatchGoldenBoneLengths) {
  REQUIRE_DATA();
  for (const char* clip : kClips) {
    const Mat J = load_mat(std::string("new_joints/") + clip + ".npy", 66);
    double worst = 0;
    for (Eigen::Index t = 0; t < J.rows(); ++t)
      for (int j = 1; j < kNumJoints; ++j) {
        const int p = kParents[static_cast<size_t>(j)];
        const V3 d(J(t, 3 * j) - J(t, 3 * p), J(t, 3 * j + 1) - J(t, 3 * p + 1),
                   J(t, 3 * j + 2) - J(t, 3 * p + 2));
        const V3 o(kTargetOffsets[j][0], kTargetOffsets[j][1], kTargetOffsets[j][2]);
        worst = std::max(worst, std::fabs(d.norm() - o.norm()));
      }
    std::printf("[ motion  ] %s: bone length vs target, max |diff| %.3g m\n", clip, worst);
    EXPECT_LT(worst, 5e-6) << clip;
  }
}

TEST(MotionFeatures, RecoverFromRicMatchesNewJoints) {
  REQUIRE_DATA();
  for (const char* clip : kClips) {
    const Mat F = load_mat(std::string("new_joint_vecs/") + clip + ".npy", 263);
    const Mat J = load_mat(std::string("new_joints/") + clip + ".npy", 66);
    const Mat R = recover_from_ric(F);
    ASSERT_EQ(R.rows(), J.rows());
    const double e = max_err(R, J);
    std::printf("[ motion  ] %s: recover_from_ric vs new_joints max abs error %.3g m\n", clip, e);
    EXPECT_LT(e, 1e-5) << clip;
  }
  EXPECT_THROW(recover_from_ric(Mat(3, 262)), Error);
}

// new_joints has one frame less than the clip new_joint_vecs was made from, so the last rows
// differ where the sigma-20 smoothing of the facing direction (radius 80 frames) reaches the
// missing frame; rows t < T - 81 are unaffected.
TEST(MotionFeatures, JointsToFeaturesMatchesNewJointVecs) {
  REQUIRE_DATA();
  for (const char* clip : kClips) {
    const Mat F = load_mat(std::string("new_joint_vecs/") + clip + ".npy", 263);
    const Mat J = load_mat(std::string("new_joints/") + clip + ".npy", 66);
    const Mat G = joints_to_features(J);
    ASSERT_EQ(G.rows(), J.rows() - 1);
    ASSERT_EQ(G.cols(), 263);
    const Eigen::Index clean = J.rows() - 81;
    for (const Slice& s : kSlices) {
      const double e_clean = max_abs_diff(G, F, 0, clean, s.begin, s.end);
      const double e_all = max_abs_diff(G, F, 0, G.rows(), s.begin, s.end);
      std::printf("[ motion  ] %s %-12s rows<%ld max %.3g | all rows max %.3g\n", clip, s.name,
                  static_cast<long>(clean), e_clean, e_all);
      EXPECT_LT(e_clean, 2e-5) << clip << " " << s.name;
      EXPECT_LT(e_all, 0.05) << clip << " " << s.name;
    }
    EXPECT_EQ(max_abs_diff(G, F, 0, G.rows(), 259, 263), 0.0)
        << clip << ": foot contacts must be exact";
    EXPECT_LT(max_abs_diff(G, F, 0, G.rows(), 3, 4), 1e-6) << clip << ": root height";
  }
}

// Rebuilding the missing last frame from the last feature row (its local velocities) gives
// process_file the whole original clip, and then every row must match.
TEST(MotionFeatures, JointsToFeaturesWithRebuiltLastFrameMatchesAllRows) {
  REQUIRE_DATA();
  for (const char* clip : kClips) {
    const Mat F = load_mat(std::string("new_joint_vecs/") + clip + ".npy", 263);
    const Mat J = load_mat(std::string("new_joints/") + clip + ".npy", 66);
    const Eigen::Index T = J.rows();
    double a = 0;  // half yaw at frame T-1
    for (Eigen::Index t = 0; t + 1 < T; ++t) a += F(t, 0);
    const Eigen::Quaterniond rinv(std::cos(a), 0, -std::sin(a),
                                  0);  // inverse of (cos a, 0, sin a, 0)
    Mat Jx(T + 1, 66);
    Jx.topRows(T) = J;
    for (int j = 0; j < kNumJoints; ++j) {
      const V3 lv(F(T - 1, 193 + 3 * j), F(T - 1, 194 + 3 * j), F(T - 1, 195 + 3 * j));
      const V3 p = V3(J(T - 1, 3 * j), J(T - 1, 3 * j + 1), J(T - 1, 3 * j + 2)) + rinv * lv;
      for (int c = 0; c < 3; ++c) Jx(T, 3 * j + c) = static_cast<float>(p[c]);
    }
    const Mat G = joints_to_features(Jx);
    ASSERT_EQ(G.rows(), F.rows());
    for (const Slice& s : kSlices) {
      const double e = max_abs_diff(G, F, 0, G.rows(), s.begin, s.end);
      std::printf("[ motion  ] %s %-12s (rebuilt frame) max abs error %.3g\n", clip, s.name, e);
      EXPECT_LT(e, s.begin == 259 ? 1e-30 : 2e-5) << clip << " " << s.name;
    }
  }
}

TEST(MotionFeatures, RoundTripFeaturesToJoints) {
  REQUIRE_DATA();
  // Processed joints are already floored, at the origin and facing +Z, so
  // recover_from_ric(joints_to_features(J)) must give J back (without its last frame).
  for (const char* clip : kClips) {
    const Mat J = load_mat(std::string("new_joints/") + clip + ".npy", 66);
    const Mat R = recover_from_ric(joints_to_features(J));
    const double e = max_err(R, J.topRows(J.rows() - 1));
    std::printf("[ motion  ] %s: joints -> features -> joints max abs error %.3g m\n", clip, e);
    EXPECT_LT(e, 1e-5);
  }
}

TEST(MotionFeatures, ProcessesArbitraryPlacementAndScale) {
  // A synthetic motion moved, turned and scaled must still come out facing +Z at the origin
  // with target bone lengths, so its features recover to a floored, consistent skeleton.
  const Mat S = synthetic_motion(60, 3);
  Mat M = S;
  const Eigen::AngleAxisd turn(1.1, V3::UnitY());
  for (Eigen::Index t = 0; t < M.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) {
      V3 p(S(t, 3 * j), S(t, 3 * j + 1), S(t, 3 * j + 2));
      p = turn * (1.3 * p) + V3(4, 2, -3);
      for (int c = 0; c < 3; ++c) M(t, 3 * j + c) = static_cast<float>(p[c]);
    }
  const Mat F = joints_to_features(M);
  EXPECT_TRUE(F.allFinite());
  const Mat R = recover_from_ric(F);
  float miny = 1e9f;
  for (Eigen::Index t = 0; t < R.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) miny = std::min(miny, R(t, 3 * j + 1));
  EXPECT_NEAR(miny, 0.0f, 1e-5f);
  EXPECT_NEAR(R(0, 0), 0.0f, 1e-6f);
  EXPECT_NEAR(R(0, 2), 0.0f, 1e-6f);
  for (int j = 1; j < kNumJoints; ++j) {
    const int p = kParents[static_cast<size_t>(j)];
    const V3 d(R(5, 3 * j) - R(5, 3 * p), R(5, 3 * j + 1) - R(5, 3 * p + 1),
               R(5, 3 * j + 2) - R(5, 3 * p + 2));
    EXPECT_NEAR(d.norm(),
                V3(kTargetOffsets[j][0], kTargetOffsets[j][1], kTargetOffsets[j][2]).norm(), 1e-5)
        << j;
  }
  EXPECT_THROW(joints_to_features(Mat(1, 66)), Error);
  EXPECT_THROW(joints_to_features(Mat(5, 63)), Error);
  Mat bad = M;
  bad(2, 5) = std::nanf("");
  EXPECT_THROW(joints_to_features(bad), Error);
}

// ---------------------------------------------------------------- filters

TEST(MotionFilter, GaussianMatchesScipyNearest) {
  const double x[10] = {0, 1, 0, 0, 3, 2, -1, 0, 0, 5};
  // scipy.ndimage.gaussian_filter1d(x, sigma, mode="nearest") (scipy 1.17)
  const double s1[10] = {0.24237293753044495, 0.41250671546542106, 0.41267472053416177,
                         0.8834558576118842,  1.6312140335808216,  1.2826328137730854,
                         0.2698012654424469,  0.17209049237165397, 1.457915414302958,
                         3.4931944730194426};
  const double s20[10] = {1.7751457838857987, 1.867932452606876,  1.9622189007789714,
                          2.057795916954019,  2.1544450129168062, 2.2519399128332114,
                          2.350048136560391,  2.4485326587297798, 2.5471536239195105,
                          2.64567009726476};
  const double s25[10] = {0.31614694631412743, 0.46601110095844517, 0.6280237989740615,
                          0.7787775984918351,  0.9100276698224457,  1.054866379161861,
                          1.2893712045692318,  1.690924603610773,   2.2767958556250116,
                          2.975758552317921};
  double y[10];
  const std::pair<double, const double*> cases[] = {{1.0, s1}, {20.0, s20}, {2.5, s25}};
  for (const auto& c : cases) {
    gaussian_filter1d_nearest(x, y, 10, 1, c.first);
    for (int i = 0; i < 10; ++i)
      EXPECT_NEAR(y[i], c.second[i], 1e-14) << "sigma " << c.first << " i " << i;
  }
  EXPECT_EQ(gaussian_kernel1d(1.0).size(), 9u);
  EXPECT_EQ(gaussian_kernel1d(20.0).size(), 161u);
}

TEST(MotionFilter, FloorAndSmoothing) {
  Mat J = synthetic_motion(40, 11);
  for (Eigen::Index t = 0; t < J.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) J(t, 3 * j + 1) += 0.7f;
  postprocess_joints(J, /*smooth=*/false);
  float lo = 1e9f;
  for (Eigen::Index t = 0; t < J.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) lo = std::min(lo, J(t, 3 * j + 1));
  EXPECT_EQ(lo, 0.0f);
  Mat S = J;
  postprocess_joints(S, /*smooth=*/true);
  for (Eigen::Index t = 0; t < S.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) EXPECT_GE(S(t, 3 * j + 1), 0.0f);
  // Smoothing is per column over time: a constant track stays constant.
  Mat C = Mat::Constant(30, 66, 0.25f);
  const Mat Cs = smooth_over_time(C, 1.0);
  EXPECT_LT(max_err(C, Cs), 1e-7);
  Mat four_cols(2, 4);
  EXPECT_THROW(place_on_floor(four_cols), Error);
}

TEST(MotionPostprocess, FloorPerFrame) {
  // Frames 0-9 keep a take whose floor is at 0.7, frames 10-19 stand on their own floor at 0.2.
  Mat J = synthetic_motion(20, 3);
  for (Eigen::Index t = 0; t < J.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) J(t, 3 * j + 1) += t < 10 ? 0.7f : 0.2f;
  std::vector<uint8_t> late(20, 0);
  for (int t = 10; t < 20; ++t) late[static_cast<size_t>(t)] = 1;
  const float own = floor_height(J, late);
  EXPECT_LE(own, floor_height(J) + 0.5f + 1e-6f);
  EXPECT_EQ(floor_height(J, std::vector<uint8_t>(20, 0)), std::numeric_limits<float>::infinity());
  std::vector<float> floors(20, 0.3f);
  Mat K = J;
  postprocess_joints_on(K, floors, /*smooth=*/false);
  for (Eigen::Index t = 0; t < J.rows(); ++t)
    for (int j = 0; j < kNumJoints; ++j) EXPECT_FLOAT_EQ(K(t, 3 * j + 1), J(t, 3 * j + 1) - 0.3f);
  EXPECT_THROW(postprocess_joints_on(K, std::vector<float>(19, 0.0f)), Error);
  EXPECT_THROW(floor_height(J, std::vector<uint8_t>(3, 1)), Error);
}

// ---------------------------------------------------------------- writers

TEST(MotionExport, NpyAndJson) {
  const Mat J = synthetic_motion(7, 5);
  const std::string path = ::testing::TempDir() + "motionclr_joints.npy";
  write_joints_npy(path, J);
  const NpyArray a = read_npy(path);
  EXPECT_EQ(a.shape, (std::vector<int64_t>{7, 22, 3}));
  for (Eigen::Index i = 0; i < J.size(); ++i)
    EXPECT_EQ(a.data[static_cast<size_t>(i)], J.data()[i]);
  std::remove(path.c_str());

  const auto doc = nlohmann::json::parse(joints_to_json(J));
  EXPECT_EQ(doc["fps"], 20);
  ASSERT_EQ(doc["joints"].size(), 7u);
  ASSERT_EQ(doc["joints"][0].size(), 22u);
  ASSERT_EQ(doc["joints"][0][0].size(), 3u);
  for (Eigen::Index t = 0; t < 7; ++t)
    for (int j = 0; j < 22; ++j)
      for (int c = 0; c < 3; ++c)
        EXPECT_EQ(doc["joints"][t][j][c].get<float>(), J(t, 3 * j + c)) << "float must round-trip";
  EXPECT_EQ(doc["joint_names"][15], "head");
  EXPECT_EQ(doc["parents"][21], 19);
  EXPECT_EQ(doc["parents"][0], -1);
}

TEST(MotionExport, BvhHierarchyAndReplay) {
  const Mat J = synthetic_motion(120, 21);
  for (bool fit : {true, false}) {
    BvhOptions o;
    o.fit_branch_rest_to_motion = fit;
    const std::string text = joints_to_bvh(J, o);
    const Bvh b = parse_bvh(text);
    ASSERT_EQ(b.joints.size(), 22u);
    EXPECT_EQ(b.joints[0].name, "pelvis");
    EXPECT_EQ(b.joints[0].channels.size(), 6u);
    for (size_t k = 1; k < b.joints.size(); ++k) EXPECT_EQ(b.joints[k].channels.size(), 3u);
    EXPECT_EQ(b.frames, 120);
    EXPECT_NEAR(b.frame_time, 0.05, 1e-9);
    // Rest offsets of the T-pose target skeleton (fitting changes nothing for this input).
    for (const auto& bj : b.joints) {
      int j = 0;
      while (kJointNames[static_cast<size_t>(j)] != bj.name) ++j;
      const V3 o2 = j == 0 ? V3::Zero()
                           : V3(kTargetOffsets[j][0], kTargetOffsets[j][1], kTargetOffsets[j][2]);
      EXPECT_LT((bj.offset - o2).norm(), 2e-6) << bj.name;
    }
    const double e = max_err(bvh_fk(b), J);
    std::printf("[ motion  ] BVH replay of an FK-consistent motion (fit=%d): max error %.3g m\n",
                fit, e);
    EXPECT_LT(e, 1e-3);
    // Euler curves stay continuous (no 360-degree wraps between frames).
    double jump = 0;
    for (int f = 1; f < b.frames; ++f)
      for (size_t k = 3; k < b.motion[0].size(); ++k)
        jump = std::max(jump, std::fabs(b.motion[static_cast<size_t>(f)][k] -
                                        b.motion[static_cast<size_t>(f) - 1][k]));
    EXPECT_LT(jump, 90.0);
  }
  EXPECT_THROW(joints_to_bvh(Mat(0, 66)), Error);
}

TEST(MotionExport, BvhReplaysGoldenJoints) {
  REQUIRE_DATA();
  for (const char* clip : kClips) {
    const Mat J = load_mat(std::string("new_joints/") + clip + ".npy", 66);
    const double e_fit = max_err(bvh_fk(parse_bvh(joints_to_bvh(J))), J);
    BvhOptions tpose;
    tpose.fit_branch_rest_to_motion = false;
    const double e_tpose = max_err(bvh_fk(parse_bvh(joints_to_bvh(J, tpose))), J);
    std::printf(
        "[ motion  ] %s BVH replay max error: fitted branch rest %.3g m, plain T-pose rest %.3g "
        "m\n",
        clip, e_fit, e_tpose);
    EXPECT_LT(e_fit, 1e-3) << clip;
  }
}
