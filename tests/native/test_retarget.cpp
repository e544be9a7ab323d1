// Retargeting: the rotation building blocks, and synthetic rigs (rest matrices built here with
// arbitrary rolls, T/A poses, object transforms, 3 spine bones without collars, feet parented to
// a root bone) driven by known source poses. Every check replays the result with Blender's own
// pose formula (parent pose * parent rest^-1 * rest * T(loc) * R(q)) written out below.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "motion/skeleton.h"
#include "motionclr/retarget.h"

namespace {

// M_PI is POSIX, not C++: MSVC has it only with _USE_MATH_DEFINES.
constexpr double kPi = 3.14159265358979323846;

using Eigen::Matrix3d;
using Eigen::Matrix4d;
using Eigen::Vector3d;
namespace rt = motionclr::retarget;

double angle_deg(const Vector3d& a, const Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) * 180.0 / kPi;
}

Matrix3d random_rotation(std::mt19937& rng, double max_angle) {
  std::normal_distribution<double> n(0.0, 1.0);
  std::uniform_real_distribution<double> u(-max_angle, max_angle);
  return Eigen::AngleAxisd(u(rng), Vector3d(n(rng), n(rng), n(rng)).normalized())
      .toRotationMatrix();
}

// ---- building blocks ----

TEST(RetargetMath, SwingMapsDirectionsIncludingOpposite) {
  std::mt19937 rng(1);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int i = 0; i < 100; ++i) {
    const Vector3d a(n(rng), n(rng), n(rng)), b(n(rng), n(rng), n(rng));
    const Matrix3d r = rt::swing(a, b);
    EXPECT_LT(angle_deg(r * a, b), 1e-7);
    EXPECT_NEAR(r.determinant(), 1.0, 1e-12);
    // Least rotation: the axis a x b is left alone.
    const Vector3d axis = a.cross(b).normalized();
    EXPECT_LT((r * axis - axis).norm(), 1e-9);
  }
  const Vector3d a(0.3, -1, 0.2);
  EXPECT_LT(angle_deg(rt::swing(a, -a) * a, -a), 1e-7);
  EXPECT_TRUE(rt::swing(Vector3d::Zero(), a).isIdentity());
}

TEST(RetargetMath, FrameRotationRecoversSwingAndTwist) {
  std::mt19937 rng(2);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int i = 0; i < 100; ++i) {
    const Matrix3d truth = random_rotation(rng, kPi);
    const Vector3d a1(n(rng), n(rng), n(rng)), a2(n(rng), n(rng), n(rng));
    // Any secondary with the same perpendicular component gives the same answer.
    const Vector3d b2 = truth * a2 + 0.7 * (truth * a1);
    const Matrix3d r = rt::frame_rotation(a1, a2, truth * a1 * 2.0, b2);
    EXPECT_LT((r - truth).norm(), 1e-9);
  }
}

TEST(RetargetMath, ProcrustesFindsRotationAndFixesReflections) {
  std::mt19937 rng(3);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int i = 0; i < 50; ++i) {
    const Matrix3d truth = random_rotation(rng, kPi);
    std::vector<Vector3d> a, b;
    for (int k = 0; k < 4; ++k) {
      a.emplace_back(n(rng), n(rng), n(rng));
      b.push_back(truth * a.back() * (1.0 + 0.5 * k));  // lengths do not matter
    }
    EXPECT_LT((rt::procrustes(a, b, {}) - truth).norm(), 1e-9);
  }
  // Mirrored targets: the best PROPER rotation, never a reflection.
  const std::vector<Vector3d> a{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  const std::vector<Vector3d> b{{-1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  const Matrix3d r = rt::procrustes(a, b, {1, 1, 1});
  EXPECT_NEAR(r.determinant(), 1.0, 1e-12);
  EXPECT_NEAR((r.transpose() * r - Matrix3d::Identity()).norm(), 0.0, 1e-12);
}

TEST(RetargetMath, TwoBoneIkKeepsLengthsReachesAndKeepsThePole) {
  std::mt19937 rng(4);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int i = 0; i < 100; ++i) {
    const Vector3d r(n(rng), n(rng), n(rng));
    const Vector3d m = r + Vector3d(n(rng), n(rng), n(rng)).normalized() * 0.4;
    const Vector3d e = m + Vector3d(n(rng), n(rng), n(rng)).normalized() * 0.45;
    const Vector3d t =
        r + Vector3d(n(rng), n(rng), n(rng)).normalized() * (0.1 + 0.7 * (i % 10) / 10.0);
    const Vector3d m1 = rt::two_bone_ik(r, m, e, t);
    EXPECT_NEAR((m1 - r).norm(), 0.4, 1e-9);
    EXPECT_NEAR((t - m1).norm(), 0.45, 1e-6);  // reachable: all targets are within 0.05..0.85
    // m1 lies in the plane (r, t, m) on m's side.
    const Vector3d normal = (t - r).cross(m - r).normalized();
    EXPECT_NEAR(normal.dot(m1 - r), 0.0, 1e-9);
  }
}

TEST(RetargetMath, FootSkateRatioCountsLowFastFrames) {
  // Foot 0 slides 3 cm/frame on the floor, foot 1 slides as fast but 20 cm up: 1/2 of pairs.
  std::vector<double> feet;
  for (int t = 0; t < 11; ++t) {
    feet.insert(feet.end(), {0.03 * t, 0.01, 0.0, 0.03 * t, 0.2, 0.0});
  }
  EXPECT_DOUBLE_EQ(rt::foot_skate_ratio(feet, 11, 1, 0.0, 0.05, 0.025), 0.5);
  EXPECT_DOUBLE_EQ(rt::foot_skate_ratio(feet, 11, 1, 0.0, 0.05, 0.04), 0.0);
}

// ---- synthetic rigs ----

// The source: HumanML3D's target skeleton (arms down), posed with known local rotations.
struct SourcePose {
  std::vector<Vector3d> j;  // 22
};

SourcePose pose_source(const std::array<Matrix3d, 22>& local, const Vector3d& root) {
  using namespace motionclr::motion;
  SourcePose s;
  s.j.resize(22);
  std::array<Matrix3d, 22> g;
  for (int k = 0; k < 22; ++k) {
    const int p = kParents[k];
    const Vector3d off(kTargetOffsets[k][0], kTargetOffsets[k][1], kTargetOffsets[k][2]);
    if (p < 0) {
      g[k] = local[k];
      s.j[k] = root;
    } else {
      g[k] = g[p] * local[k];
      s.j[k] = s.j[p] + g[p] * off;
    }
  }
  return s;
}

motionclr::Mat random_motion(int frames, uint32_t seed, double max_angle) {
  std::mt19937 rng(seed);
  motionclr::Mat m(frames, 66);
  for (int t = 0; t < frames; ++t) {
    std::array<Matrix3d, 22> local;
    for (auto& r : local) r = random_rotation(rng, max_angle);
    const SourcePose s = pose_source(local, Vector3d(0.02 * t, 0.9 + 0.01 * std::sin(t), 0.03 * t));
    for (int k = 0; k < 22; ++k) {
      for (int c = 0; c < 3; ++c) m(t, k * 3 + c) = static_cast<float>(s.j[k][c]);
    }
  }
  return m;
}

struct BoneSpec {
  std::string name, parent;
  Vector3d head, tail;
  double roll;  // radians about the bone's axis: any convention must work
};

rt::Rig build_rig(const std::vector<BoneSpec>& specs,
                  const Matrix4d& object = Matrix4d::Identity()) {
  rt::Rig rig;
  rig.object_matrix = object;
  std::map<std::string, int> index;
  for (const BoneSpec& s : specs) {
    rt::RigBone b;
    b.name = s.name;
    b.parent = s.parent.empty() ? -1 : index.at(s.parent);
    const Vector3d y = (s.tail - s.head).normalized();
    const Vector3d ref = std::fabs(y.z()) < 0.9 ? Vector3d::UnitZ() : Vector3d::UnitY();
    const Vector3d x0 = y.cross(ref).normalized();
    const Vector3d x = Eigen::AngleAxisd(s.roll, y) * x0;
    b.rest.setIdentity();
    b.rest.block<3, 1>(0, 0) = x;
    b.rest.block<3, 1>(0, 1) = y;
    b.rest.block<3, 1>(0, 2) = x.cross(y);
    b.rest.block<3, 1>(0, 3) = s.head;
    b.tail = s.tail;
    index[s.name] = static_cast<int>(rig.bones.size());
    rig.bones.push_back(b);
  }
  return rig;
}

// A humanoid in Blender armature space (Z up, facing -Y, +X = character's left). `arm_drop` tilts
// the arms down from the horizontal (0: T-pose, 45 degrees: A-pose); `k` scales limbs unevenly
// so proportions differ from the source.
std::vector<BoneSpec> humanoid(double arm_drop, double leg_k, double arm_k, double roll_seed,
                               bool collars = true, int spine_bones = 3) {
  std::mt19937 rng(static_cast<uint32_t>(roll_seed * 1000));
  std::uniform_real_distribution<double> roll(-kPi, kPi);
  std::vector<BoneSpec> b;
  const Vector3d pelvis(0, 0.01, 0.93 * leg_k);
  const Vector3d neck = pelvis + Vector3d(0, 0.02, 0.55);
  auto add = [&](const std::string& n, const std::string& p, const Vector3d& h, const Vector3d& t) {
    b.push_back({n, p, h, t, roll(rng)});
  };
  std::vector<Vector3d> sp{pelvis};
  for (int i = 1; i <= spine_bones; ++i)
    sp.push_back(pelvis + (neck - pelvis) * (i / (spine_bones + 1.0)));
  sp.push_back(neck);
  add("hips", "", sp[0], sp[1]);
  std::string prev = "hips";
  for (int i = 1; i <= spine_bones; ++i) {
    add("spine" + std::to_string(i), prev, sp[i], sp[i + 1]);
    prev = "spine" + std::to_string(i);
  }
  const std::string chest = prev;
  add("neck", chest, neck, neck + Vector3d(0, 0, 0.12));
  add("head", "neck", neck + Vector3d(0, 0, 0.12), neck + Vector3d(0, 0, 0.3));
  const double c = std::cos(arm_drop), s = std::sin(arm_drop);
  for (int side : {1, -1}) {
    const std::string L = side > 0 ? ".L" : ".R";
    const Vector3d out(side * c, 0, -s);
    const Vector3d clav = neck + Vector3d(side * 0.03, 0, -0.05);
    const Vector3d sh = clav + Vector3d(side * 0.14, 0, 0);
    if (collars) add("collar" + L, chest, clav, sh);
    const Vector3d el = sh + out * 0.27 * arm_k, wr = el + out * 0.25 * arm_k;
    add("upper_arm" + L, collars ? "collar" + L : chest, sh, el);
    add("forearm" + L, "upper_arm" + L, el, wr);
    add("hand" + L, "forearm" + L, wr, wr + out * 0.18);
    const Vector3d hip = pelvis + Vector3d(side * 0.09, 0, -0.06);
    const Vector3d kn = hip + Vector3d(0, -0.01, -0.41 * leg_k);
    const Vector3d an = kn + Vector3d(0, 0.01, -0.42 * leg_k);
    const Vector3d toe = an + Vector3d(0, -0.13, -0.06);
    add("thigh" + L, "hips", hip, kn);
    add("shin" + L, "thigh" + L, kn, an);
    add("foot" + L, "shin" + L, an, toe);
    add("toe" + L, "foot" + L, toe, toe + Vector3d(0, -0.05, 0));
  }
  return b;
}

rt::BoneMap map_by_name(const rt::Rig& rig, const std::map<int, std::string>& names) {
  rt::BoneMap m;
  m.fill(-1);
  for (const auto& [j, n] : names) {
    for (size_t b = 0; b < rig.bones.size(); ++b) {
      if (rig.bones[b].name == n) m[j] = static_cast<int>(b);
    }
  }
  return m;
}

std::map<int, std::string> humanoid_names(bool collars, int spine_bones) {
  std::map<int, std::string> m = {{0, "hips"},         {1, "thigh.L"},    {2, "thigh.R"},
                                  {4, "shin.L"},       {5, "shin.R"},     {7, "foot.L"},
                                  {8, "foot.R"},       {10, "toe.L"},     {11, "toe.R"},
                                  {12, "neck"},        {15, "head"},      {16, "upper_arm.L"},
                                  {17, "upper_arm.R"}, {18, "forearm.L"}, {19, "forearm.R"},
                                  {20, "hand.L"},      {21, "hand.R"}};
  if (collars) {
    m[13] = "collar.L";
    m[14] = "collar.R";
  }
  if (spine_bones == 3) {
    m[3] = "spine1";
    m[6] = "spine2";
    m[9] = "spine3";
  }
  return m;
}

// Blender's pose evaluation of a result frame: armature-space pose matrix of every bone.
std::vector<Matrix4d> blender_pose(const rt::Rig& rig, const rt::Result& r, int t) {
  std::vector<Matrix4d> pose(rig.bones.size());
  for (size_t b = 0; b < rig.bones.size(); ++b) {
    const double* q = &r.rotations[(t * r.bones + b) * 4];
    const double* l = &r.locations[(t * r.bones + b) * 3];
    Matrix4d basis = Matrix4d::Identity();
    basis.block<3, 3>(0, 0) = Eigen::Quaterniond(q[0], q[1], q[2], q[3]).toRotationMatrix();
    basis.block<3, 1>(0, 3) = Vector3d(l[0], l[1], l[2]);
    const rt::RigBone& bone = rig.bones[b];
    pose[b] = bone.parent < 0 ? Matrix4d(bone.rest * basis)
                              : Matrix4d(pose[bone.parent] * rig.bones[bone.parent].rest.inverse() *
                                         bone.rest * basis);
  }
  return pose;
}

Vector3d world_head(const rt::Rig& rig, const std::vector<Matrix4d>& pose, const rt::Result& r,
                    int t, int b) {
  const Vector3d h = pose[b].block<3, 1>(0, 3);
  const Vector3d off(r.object_offset[t * 3], r.object_offset[t * 3 + 1],
                     r.object_offset[t * 3 + 2]);
  return rig.object_matrix.block<3, 3>(0, 0) * h + rig.object_matrix.block<3, 1>(0, 3) + off;
}

Vector3d to_blender(const motionclr::Mat& m, int t, int j) {
  return {m(t, j * 3), -m(t, j * 3 + 2), m(t, j * 3 + 1)};
}

// The segments whose directions must follow the source exactly: each mapped joint to its
// main-chain child (the bone's direction as the acceptance tests measure it).
const std::vector<std::pair<int, int>> kSegments = {
    {0, 3},   {3, 6},   {6, 9}, {9, 12}, {12, 15}, {13, 16}, {14, 17}, {16, 18}, {17, 19},
    {18, 20}, {19, 21}, {1, 4}, {2, 5},  {4, 7},   {5, 8},   {7, 10},  {8, 11}};

// Max direction error (degrees) over frames and the segments whose two ends are mapped, with
// positions from Blender's own pose formula; also checks them against the result's FK.
double max_direction_error(const rt::Rig& rig, const rt::Result& r, const motionclr::Mat& src,
                           const std::vector<int>& skip_joints = {}) {
  double worst = 0;
  const Matrix3d yaw = Eigen::AngleAxisd(r.facing_yaw, Vector3d::UnitZ()).toRotationMatrix();
  for (int t = 0; t < r.frames; ++t) {
    const auto pose = blender_pose(rig, r, t);
    for (auto [a, b] : kSegments) {
      // Walk b down/up to mapped joints: a->b segments over an unmapped joint use the next one.
      int ja = a, jb = b;
      if (r.bone_map[ja] < 0) continue;
      while (jb >= 0 && r.bone_map[jb] < 0 && jb != 10 && jb != 11) {
        // next joint along the chain (spine1->spine2->spine3->neck)
        jb = jb == 3 ? 6 : jb == 6 ? 9 : jb == 9 ? 12 : -1;
      }
      if (jb < 0 || r.bone_map[jb] < 0) continue;
      if (std::find(skip_joints.begin(), skip_joints.end(), ja) != skip_joints.end()) continue;
      const Vector3d pa = world_head(rig, pose, r, t, r.bone_map[ja]);
      const Vector3d pb = world_head(rig, pose, r, t, r.bone_map[jb]);
      const Vector3d want = yaw * (to_blender(src, t, jb) - to_blender(src, t, ja));
      worst = std::max(worst, angle_deg(pb - pa, want));
      // Blender's evaluation agrees with the solver's own forward kinematics.
      const Vector3d fk(&r.joints_world[(t * 22 + jb) * 3]);
      EXPECT_LT((fk - pb).norm(), 1e-6 * std::max(1.0, pb.norm())) << "joint " << jb;
    }
  }
  return worst;
}

rt::Options no_lock() {
  rt::Options o;
  o.foot_lock = false;
  return o;
}

TEST(Retarget, TPoseRigWithRandomRollsReproducesKnownPoses) {
  const rt::Rig rig = build_rig(humanoid(0.0, 1.0, 1.0, 0.1));
  const auto src = random_motion(30, 11, 1.2);
  const rt::Result r = rt::retarget(src, rig, map_by_name(rig, humanoid_names(true, 3)), no_lock());
  EXPECT_LT(max_direction_error(rig, r, src), 1e-4);
  EXPECT_DOUBLE_EQ(r.facing_yaw, 0.0);
}

TEST(Retarget, APoseRigWithOtherProportionsAndRolls) {
  const rt::Rig rig = build_rig(humanoid(0.8, 1.2, 0.8, 0.7));
  const auto src = random_motion(30, 12, 1.2);
  const rt::Result r = rt::retarget(src, rig, map_by_name(rig, humanoid_names(true, 3)), no_lock());
  EXPECT_LT(max_direction_error(rig, r, src), 1e-4);
}

TEST(Retarget, ThreeSpineBonesNoCollarsFilledByArcLength) {
  // Only the pelvis and the neck are named: the three spine bones are found between them.
  const rt::Rig rig = build_rig(humanoid(0.3, 1.0, 1.0, 0.3, false, 3));
  const auto src = random_motion(20, 13, 1.0);
  const rt::Result r =
      rt::retarget(src, rig, map_by_name(rig, humanoid_names(false, 0)), no_lock());
  EXPECT_EQ(rig.bones[r.bone_map[3]].name, "spine1");
  EXPECT_EQ(rig.bones[r.bone_map[6]].name, "spine2");
  EXPECT_EQ(rig.bones[r.bone_map[9]].name, "spine3");
  EXPECT_EQ(r.bone_map[13], -1);
  EXPECT_LT(max_direction_error(rig, r, src), 1e-4);
}

TEST(Retarget, ZeroOffsetMocapJointsAreNotSegments) {
  // cgspeed's CMU skeleton in Blender: "Neck" and both collars start where "Spine1" starts (zero
  // BVH offsets). The spine filler must not take that zero-offset bone for spine3, and the
  // collars, which start on spine2, only drop out of its twist.
  std::vector<BoneSpec> specs = humanoid(0.2, 1.0, 1.0, 0.5, true, 2);
  std::vector<BoneSpec> out;
  Vector3d chest;
  for (BoneSpec b : specs) {
    if (b.name == "neck") b.parent = "neck0";
    if (b.name == "collar.L" || b.name == "collar.R") b.head = chest;
    out.push_back(b);
    if (b.name == "spine2") {
      chest = b.head;
      out.push_back({"neck0", "spine2", chest, chest + Vector3d(0, 0, 0.05), 0.3});
    }
  }
  const rt::Rig rig = build_rig(out);
  auto names = humanoid_names(true, 0);
  names[3] = "spine1";
  names[6] = "spine2";
  const auto src = random_motion(20, 15, 1.0);
  const rt::Result r = rt::retarget(src, rig, map_by_name(rig, names), no_lock());
  EXPECT_EQ(r.bone_map[9], -1);  // spine3: "neck0" starts on spine2, so no bone is left for it
  EXPECT_LT(max_direction_error(rig, r, src), 1e-4);
}

TEST(Retarget, OneOrTwoSpineBonesTakeTheNearestJoints) {
  for (int n : {1, 2, 5}) {
    const rt::Rig rig = build_rig(humanoid(0.2, 1.0, 1.0, 0.4, true, n));
    const auto src = random_motion(10, 14, 1.0);
    const rt::Result r =
        rt::retarget(src, rig, map_by_name(rig, humanoid_names(true, 0)), no_lock());
    int mapped = 0;
    for (int j : {3, 6, 9}) mapped += r.bone_map[j] >= 0;
    EXPECT_EQ(mapped, std::min(n, 3)) << n << " spine bones";
    EXPECT_LT(max_direction_error(rig, r, src), 1e-4) << n << " spine bones";
  }
}

TEST(Retarget, FeetParentedToARootBoneArePlacedInArmatureSpace) {
  std::vector<BoneSpec> specs = humanoid(0.0, 1.0, 1.0, 0.5);
  specs.insert(specs.begin(), BoneSpec{"root", "", {0, 0, 0}, {0, -0.3, 0}, 0.0});
  for (BoneSpec& b : specs) {
    if (b.name == "hips") b.parent = "root";
    if (b.name == "foot.L" || b.name == "foot.R" || b.name == "hand.L") b.parent = "root";
  }
  const rt::Rig rig = build_rig(specs);
  const auto src = random_motion(20, 15, 1.0);
  const rt::Result r = rt::retarget(src, rig, map_by_name(rig, humanoid_names(true, 3)), no_lock());
  EXPECT_LT(max_direction_error(rig, r, src), 1e-4);
  // The IK-style feet and hand sit where the limb ends, and keep the limb's orientation.
  for (int t = 0; t < r.frames; ++t) {
    const auto pose = blender_pose(rig, r, t);
    for (auto [foot, shin] : {std::pair<int, int>{7, 4}, {8, 5}, {20, 18}}) {
      const int fb = r.bone_map[foot], sb = r.bone_map[shin];
      const Vector3d shin_tail = pose[sb].block<3, 3>(0, 0) *
                                     rig.bones[sb].rest.block<3, 3>(0, 0).transpose() *
                                     (rig.bones[sb].tail - rig.bones[sb].rest.block<3, 1>(0, 3)) +
                                 pose[sb].block<3, 1>(0, 3);
      EXPECT_LT((pose[fb].block<3, 1>(0, 3) - shin_tail).norm(), 1e-6);
    }
  }
}

TEST(Retarget, ScaledAndRotatedObjects) {
  for (double scale : {0.01, 100.0}) {
    // FBX style: centimetre bones, 90 degrees about X (armature Y up), object scaled.
    std::vector<BoneSpec> specs = humanoid(0.6, 1.0, 1.0, 0.9);
    const Matrix3d to_y_up = Eigen::AngleAxisd(-kPi / 2, Vector3d::UnitX()).toRotationMatrix();
    for (BoneSpec& b : specs) {
      b.head = to_y_up * b.head / scale;
      b.tail = to_y_up * b.tail / scale;
    }
    Matrix4d obj = Matrix4d::Identity();
    obj.block<3, 3>(0, 0) =
        Eigen::AngleAxisd(kPi / 2, Vector3d::UnitX()).toRotationMatrix() * scale;
    obj.block<3, 1>(0, 3) = Vector3d(1.5, -2.0, 0.25);
    const rt::Rig rig = build_rig(specs, obj);
    const auto src = random_motion(20, 16, 1.0);
    for (auto target : {rt::RootTarget::Bone, rt::RootTarget::Object}) {
      rt::Options o = no_lock();
      o.root_target = target;
      const rt::Result r = rt::retarget(src, rig, map_by_name(rig, humanoid_names(true, 3)), o);
      EXPECT_NEAR(r.facing_yaw, 0.0, 1e-9);
      EXPECT_LT(max_direction_error(rig, r, src), 1e-4) << "scale " << scale;
      // World units per source metre stay near 1: the rig is human sized in world space.
      EXPECT_NEAR(r.hip_scale, 1.0, 0.15);
      // The root follows the source trajectory, scaled, in world space.
      const auto pose0 = blender_pose(rig, r, 0), pose9 = blender_pose(rig, r, 9);
      const Vector3d moved =
          world_head(rig, pose9, r, 9, r.root_bone) - world_head(rig, pose0, r, 0, r.root_bone);
      const Vector3d want = r.hip_scale * (to_blender(src, 9, 0) - to_blender(src, 0, 0));
      EXPECT_LT((moved - want).norm(), 1e-6);
    }
  }
}

TEST(Retarget, MotionTurnsToTheRigsFacing) {
  // The rig stands turned 90 degrees about world Z (facing +X): the motion is turned with it.
  Matrix4d obj = Matrix4d::Identity();
  obj.block<3, 3>(0, 0) = Eigen::AngleAxisd(kPi / 2, Vector3d::UnitZ()).toRotationMatrix();
  const rt::Rig rig = build_rig(humanoid(0.4, 1.0, 1.0, 0.8), obj);
  const auto src = random_motion(15, 18, 1.0);
  const auto map = map_by_name(rig, humanoid_names(true, 3));
  const rt::Result r = rt::retarget(src, rig, map, no_lock());
  EXPECT_NEAR(r.facing_yaw, kPi / 2, 1e-9);
  EXPECT_LT(max_direction_error(rig, r, src), 1e-4);
  rt::Options keep = no_lock();
  keep.align_facing = false;
  const rt::Result k = rt::retarget(src, rig, map, keep);
  EXPECT_EQ(k.facing_yaw, 0.0);
  EXPECT_LT(max_direction_error(rig, k, src), 1e-4);
}

TEST(Retarget, RootModes) {
  const rt::Rig rig = build_rig(humanoid(0.0, 1.0, 1.0, 0.2));
  const auto src = random_motion(40, 17, 0.3);
  const auto map = map_by_name(rig, humanoid_names(true, 3));
  for (auto mode : {rt::RootMode::Vertical, rt::RootMode::InPlace}) {
    rt::Options o;
    o.root_mode = mode;
    const rt::Result r = rt::retarget(src, rig, map, o);
    EXPECT_FALSE(r.foot_lock_applied);
    double drift = 0;
    for (int t = 0; t < r.frames; ++t) {
      const Vector3d p(&r.joints_world[t * 66]);
      drift = std::max(drift, std::hypot(p.x(), p.y() - 0.01));
      // Height follows the source (scaled) in every mode.
      const Vector3d p0(&r.joints_world[0]);
      EXPECT_NEAR(p.z() - p0.z(), r.hip_scale * (src(t, 1) - src(0, 1)), 1e-6);
    }
    // The source walks 0.02 + 0.03 m/frame: 1.4 m horizontally over 40 frames.
    EXPECT_LT(drift, mode == rt::RootMode::Vertical ? 1e-9 : 0.1);
  }
}

// Thigh and shin lengths (head to child head) of a posed frame are the rest lengths.
void expect_leg_lengths(const rt::Rig& rig, const rt::Result& r,
                        const std::vector<Eigen::Matrix4d>& pose) {
  for (auto [a, b] : {std::pair<int, int>{1, 4}, {4, 7}, {2, 5}, {5, 8}}) {
    const int ba = r.bone_map[a], bb = r.bone_map[b];
    const double rest =
        (rig.bones[bb].rest.block<3, 1>(0, 3) - rig.bones[ba].rest.block<3, 1>(0, 3)).norm();
    const double now = (pose[bb].block<3, 1>(0, 3) - pose[ba].block<3, 1>(0, 3)).norm();
    EXPECT_NEAR(now, rest, 1e-9) << "bones " << ba << "-" << bb;
  }
}

// A bent-knee stance on the floor whose whole body slides `slide` per frame along +Z and bobs
// `bob` up and down: both feet stay in contact and skate.
motionclr::Mat sliding_stance(int T, double slide, double bob) {
  motionclr::Mat src(T, 66);
  std::array<Matrix3d, 22> local;
  for (auto& r : local) r.setIdentity();
  local[16] = Eigen::AngleAxisd(0.3, Vector3d::UnitZ()).toRotationMatrix();
  for (int k : {1, 2, 7, 8})
    local[k] = Eigen::AngleAxisd(-0.4, Vector3d::UnitX()).toRotationMatrix();
  for (int k : {4, 5}) local[k] = Eigen::AngleAxisd(0.8, Vector3d::UnitX()).toRotationMatrix();
  SourcePose stand = pose_source(local, Vector3d::Zero());
  double low = 1e9;
  for (const auto& p : stand.j) low = std::min(low, p.y());
  for (int t = 0; t < T; ++t) {
    for (int k = 0; k < 22; ++k) {
      const Vector3d p = stand.j[k] + Vector3d(0.0, -low + bob * std::sin(0.3 * t), slide * t);
      for (int c = 0; c < 3; ++c) src(t, k * 3 + c) = static_cast<float>(p[c]);
    }
  }
  return src;
}

TEST(Retarget, FootLockPinsContactsAndKeepsBoneLengths) {
  // Standing with bent knees while the whole body slides 4 mm per frame and bobs: both feet are
  // in contact and skate; locking must pin them (every pin stays within reach).
  const int T = 40;
  const motionclr::Mat src = sliding_stance(T, 0.004, 0.02);
  const rt::Rig rig = build_rig(humanoid(0.5, 1.1, 1.0, 0.6));
  rt::Options o;
  o.skate_speed = 0.003;  // make the 4 mm/frame slide count as skating
  const rt::Result r = rt::retarget(src, rig, map_by_name(rig, humanoid_names(true, 3)), o);
  ASSERT_TRUE(r.foot_lock_applied);
  EXPECT_GT(r.foot_skate_before, 0.9);
  EXPECT_LE(r.foot_skate_after, r.foot_skate_before);
  EXPECT_LT(r.foot_skate_after, 0.05);
  int contacts = 0;
  for (char c : r.contacts) contacts += c;
  EXPECT_EQ(contacts, 2 * T);
  // Pinned: the toes (where contacts are detected and held) do not move, the ankles are where the
  // posed bones put them; bone lengths (head to child head) are the rest lengths.
  for (int t = 0; t < T; ++t) {
    const auto pose = blender_pose(rig, r, t);
    for (int toe : {10, 11}) {
      const Vector3d a(&r.joints_world[(t * 22 + toe) * 3]), a0(&r.joints_world[toe * 3]);
      // Held across the floor; its height is left to the motion (here the body bobs 2 cm).
      EXPECT_LT(Vector3d(a.x() - a0.x(), a.y() - a0.y(), 0.0).norm(), 1e-6) << (a - a0).transpose();
    }
    for (int ankle : {7, 8}) {
      const Vector3d a(&r.joints_world[(t * 22 + ankle) * 3]);
      const Vector3d pa = pose[r.bone_map[ankle]].block<3, 1>(0, 3);
      EXPECT_LT((pa - a).norm(), 1e-6);
    }
    expect_leg_lengths(rig, r, pose);
  }
  // The upper body still follows the source exactly.
  EXPECT_LT(max_direction_error(rig, r, src, {1, 2, 4, 5}), 1e-4);
}

TEST(Retarget, FootLockTurnsNoLegFurtherThanItsLimit) {
  // Bent-knee stance sliding 1 cm per frame: pinning each toe at its contact's mean would swing
  // the legs far; with lock_max_leg_change no thigh or shin turns more than the limit in any
  // frame, the cut-short frames are counted, and bone lengths stay exact.
  const int T = 40;
  const motionclr::Mat src = sliding_stance(T, 0.01, 0.0);
  const rt::Rig rig = build_rig(humanoid(0.5, 1.1, 1.0, 0.6));
  rt::Options o;
  o.contact_speed = 0.02;  // the 1 cm/frame slide still counts as a contact
  const rt::BoneMap map = map_by_name(rig, humanoid_names(true, 3));
  const rt::Result free = rt::retarget(src, rig, map, o);
  ASSERT_TRUE(free.foot_lock_applied);
  ASSERT_GT(free.leg_change_max_deg, 8.0);
  EXPECT_EQ(free.lock_frames_limited, 0);
  o.lock_max_leg_change = 4.0;
  const rt::Result r = rt::retarget(src, rig, map, o);
  EXPECT_LE(r.leg_change_max_deg, 4.0 + 1e-6);
  EXPECT_GT(r.lock_frames_limited, 0);
  EXPECT_LT(r.leg_change_mean_deg, free.leg_change_mean_deg);
  for (int t = 0; t < T; ++t) {
    const auto pose = blender_pose(rig, r, t);
    expect_leg_lengths(rig, r, pose);
  }
}

TEST(Retarget, MissingRequiredBonesAreNamed) {
  const rt::Rig rig = build_rig(humanoid(0.0, 1.0, 1.0, 0.1));
  auto names = humanoid_names(true, 3);
  names.erase(18);
  names.erase(7);
  try {
    rt::retarget(random_motion(2, 1, 0.1), rig, map_by_name(rig, names), {});
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("left_elbow"), std::string::npos) << msg;
    EXPECT_NE(msg.find("left_ankle"), std::string::npos) << msg;
  }
  auto dup = map_by_name(rig, humanoid_names(true, 3));
  dup[19] = dup[18];
  EXPECT_THROW(rt::retarget(random_motion(2, 1, 0.1), rig, dup, {}), motionclr::Error);
  motionclr::Mat bad = random_motion(2, 1, 0.1);
  bad(1, 5) = std::nanf("");
  EXPECT_THROW(rt::retarget(bad, rig, map_by_name(rig, humanoid_names(true, 3)), {}),
               motionclr::Error);
}

TEST(Retarget, ImporterNoiseInRestMatricesIsCorrectedAndShearIsRefused) {
  // glTF imports at object scale 100 carry rest rotations that are orthonormal only to ~3e-4.
  const rt::Rig clean = build_rig(humanoid(0.3, 1.0, 1.0, 0.4));
  rt::Rig noisy = clean;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> noise(-3e-4, 3e-4);
  for (auto& b : noisy.bones) {
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) b.rest(r, c) += noise(rng);
  }
  const auto src = random_motion(20, 3, 1.0);
  const auto map = map_by_name(clean, humanoid_names(true, 3));
  const rt::Result a = rt::retarget(src, clean, map, no_lock());
  const rt::Result b = rt::retarget(src, noisy, map, no_lock());
  EXPECT_GT(b.rest_deviation, 1e-4);
  EXPECT_LT(b.rest_deviation, 2e-3);
  EXPECT_LT(a.rest_deviation, 1e-12);
  double worst = 0;
  for (size_t i = 0; i < a.joints_world.size(); ++i)
    worst = std::max(worst, std::fabs(a.joints_world[i] - b.joints_world[i]));
  EXPECT_LT(worst, 2e-3);  // metres: the corrected rests are within the noise of the clean ones
  // A real shear (5 % between two axes) is refused, naming the bone and the deviation.
  rt::Rig sheared = clean;
  sheared.bones[5].rest(0, 1) += 0.05;
  try {
    rt::retarget(src, sheared, map, no_lock());
    FAIL() << "expected an error";
  } catch (const motionclr::Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find(sheared.bones[5].name), std::string::npos) << msg;
    EXPECT_NE(msg.find("off orthonormal by 0.0"), std::string::npos) << msg;
  }
}

}  // namespace
