// The retarget pipeline: source placement in world space, per-joint rotations, foot locking on
// the target, then per-bone local rotations and locations through the rig's own hierarchy.
#include <algorithm>
#include <cmath>
#include <string>

#include "retarget/foot_lock.h"
#include "retarget/prepared.h"

namespace motionclr::retarget {

using Eigen::Matrix3d;
using Eigen::Quaterniond;
using Eigen::Vector3d;

namespace {

// M_PI is POSIX, not C++: MSVC has it only with _USE_MATH_DEFINES.
constexpr double kPi = 3.14159265358979323846;

// HumanML3D (x, y, z), Y up, facing +Z -> Blender (x, -z, y), Z up, facing -Y.
Vector3d to_blender(const Vector3d& v) { return {v.x(), -v.z(), v.y()}; }

double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3.0 - 2.0 * x);
}

// MoMask's floor estimate: the mean of the per-frame lowest foot heights between their 25th and
// 50th percentiles (robust to a few frames of penetration and to jumps).
double estimate_floor(const Mat& j) {
  std::vector<double> low;
  low.reserve(j.rows());
  for (Eigen::Index t = 0; t < j.rows(); ++t) {
    double m = 1e30;
    for (int k : {kLAnkle, kRAnkle, kLFoot, kRFoot}) m = std::min(m, double(j(t, k * 3 + 1)));
    low.push_back(m);
  }
  std::sort(low.begin(), low.end());
  const size_t a = low.size() / 4, b = std::max(a + 1, low.size() / 2);
  double sum = 0;
  for (size_t i = a; i < b; ++i) sum += low[i];
  return sum / double(b - a);
}

// Removes the slow part of a horizontal trajectory (centred moving average over about a second),
// keeping sway and bob: "in place" root motion. The ends are padded by point reflection, which
// continues a steady walk, so the first and last frames stay in place too.
std::vector<Vector3d> remove_drift(const std::vector<Vector3d>& h, int window) {
  const int n = static_cast<int>(h.size());
  auto at = [&](int k) -> Vector3d {
    if (n == 1) return h[0];
    if (k < 0) return 2.0 * h[0] - h[std::min(n - 1, -k)];
    if (k > n - 1) return 2.0 * h[n - 1] - h[std::max(0, 2 * (n - 1) - k)];
    return h[k];
  };
  std::vector<Vector3d> out(h.size());
  for (int t = 0; t < n; ++t) {
    Vector3d mean = Vector3d::Zero();
    for (int k = t - window; k <= t + window; ++k) mean += at(k);
    out[t] = h[t] - mean / double(2 * window + 1);
  }
  return out;
}

// Thigh plus shin of the source, median over frames and mean of both sides (metres).
double source_leg_length(const Mat& j) {
  std::vector<double> len;
  len.reserve(j.rows());
  auto p = [&](Eigen::Index t, int k) -> Vector3d {
    return {j(t, k * 3), j(t, k * 3 + 1), j(t, k * 3 + 2)};
  };
  for (Eigen::Index t = 0; t < j.rows(); ++t) {
    double sum = 0;
    for (auto [hip, knee, ankle] :
         {std::array<int, 3>{kLHip, kLKnee, kLAnkle}, {kRHip, kRKnee, kRAnkle}}) {
      sum += (p(t, knee) - p(t, hip)).norm() + (p(t, ankle) - p(t, knee)).norm();
    }
    len.push_back(sum / 2.0);
  }
  std::nth_element(len.begin(), len.begin() + len.size() / 2, len.end());
  return len[len.size() / 2];
}

}  // namespace

Result retarget(const Mat& joints, const Rig& rig_in, const BoneMap& map, const Options& opt) {
  if (joints.cols() != kJoints * 3) throw Error("joints must have 66 columns (22 joints x xyz)");
  if (joints.rows() < 1) throw Error("joints need at least one frame");
  if (!joints.allFinite()) throw Error("joints contain NaN or infinite values");
  if (!(opt.fps > 0.0)) throw Error("fps must be positive");
  // Every rest below is an exact rotation: importer float noise is corrected here, once.
  double rest_noise = 0.0;
  const Rig rig = conditioned_rig(rig_in, &rest_noise);
  const Prepared p = prepare(rig, map);
  const int T = static_cast<int>(joints.rows());
  const int nb = static_cast<int>(rig.bones.size());
  if (opt.root_target == RootTarget::Bone && rig.bones[p.map[kPelvis]].connected) {
    throw Error("the hips bone \"" + rig.bones[p.map[kPelvis]].name +
                "\" is connected to its parent, so root motion must go to the armature object");
  }

  const Eigen::Matrix4d& M = rig.object_matrix;
  const Matrix3d Ml = M.block<3, 3>(0, 0);
  const Matrix3d Mli = Ml.inverse();
  const Eigen::Matrix4d Minv = M.inverse();
  auto world = [&](const Vector3d& a) -> Vector3d { return Ml * a + M.block<3, 1>(0, 3); };
  auto to_armature = [&](const Vector3d& w) -> Vector3d {
    return Minv.block<3, 3>(0, 0) * w + Minv.block<3, 1>(0, 3);
  };
  auto src = [&](int t, int j) -> Vector3d {
    return {joints(t, j * 3), joints(t, j * 3 + 1), joints(t, j * 3 + 2)};
  };

  Result r;
  r.frames = T;
  r.bones = nb;
  r.bone_map = p.map;
  r.root_bone = p.map[kPelvis];
  r.rest_deviation = rest_noise;

  // ---- placement: floors, hip-height scale, facing ----
  r.source_floor = estimate_floor(joints);
  double floor = 1e30;
  for (int j : {kLAnkle, kRAnkle, kLFoot, kRFoot}) {
    if (p.usable[j]) floor = std::min(floor, world(p.rest[j]).z());
    if (p.map[j] >= 0) floor = std::min(floor, world(rig.bones[p.map[j]].tail).z());
  }
  r.target_floor = floor;
  const Vector3d pelvis_w = world(p.rest[kPelvis]);
  const double world_scale = std::cbrt(std::fabs(Ml.determinant()));
  // The hip-height ratio, measured as leg length (hip -> knee -> ankle) so that it does not
  // depend on where either skeleton puts its floor or how far its pelvis sits above the hips.
  double target_leg = 0;
  for (auto [hip, knee, ankle] :
       {std::array<int, 3>{kLHip, kLKnee, kLAnkle}, {kRHip, kRKnee, kRAnkle}}) {
    target_leg +=
        (Ml * (p.rest[knee] - p.rest[hip])).norm() + (Ml * (p.rest[ankle] - p.rest[knee])).norm();
  }
  target_leg /= 2.0;
  // Foot locking needs the stride fitted to the rig's legs first (Options::foot_lock).
  const bool lock = opt.foot_lock && opt.root_mode == RootMode::Full;
  r.hip_scale = opt.scale_root_by_hip_height || lock
                    ? std::max(1e-9, target_leg) / std::max(1e-6, source_leg_length(joints))
                    : world_scale;
  const double s = r.hip_scale;
  Vector3d left = (Ml * (p.rest[kLHip] - p.rest[kRHip])).normalized() +
                  (Ml * (p.rest[kLShoulder] - p.rest[kRShoulder])).normalized();
  Vector3d forward = left.cross(Vector3d::UnitZ());
  forward.z() = 0;
  if (forward.norm() < 1e-9) forward = -Vector3d::UnitY();  // lying rig: keep the default facing
  forward.normalize();
  // The source body's facing at frame 0, measured like the rig's (Blender axes; 0 = +Z = -Y).
  {
    const Vector3d sl = to_blender(src(0, kLHip) - src(0, kRHip)).normalized() +
                        to_blender(src(0, kLShoulder) - src(0, kRShoulder)).normalized();
    Vector3d sf = sl.cross(Vector3d::UnitZ());
    sf.z() = 0;
    r.source_start_yaw = sf.norm() > 1e-9 ? std::atan2(sf.x(), -sf.y()) : 0.0;
  }
  const double rig_yaw = std::atan2(forward.x(), -forward.y());
  if (!opt.align_facing || opt.start == Start::World) {
    r.facing_yaw = 0.0;
  } else if (opt.start == Start::Rig) {
    r.facing_yaw = std::remainder(rig_yaw - r.source_start_yaw, 2.0 * kPi);
  } else {
    r.facing_yaw = rig_yaw;
  }
  if (std::fabs(r.facing_yaw) < 1e-9) r.facing_yaw = 0.0;
  const Matrix3d yaw = Eigen::AngleAxisd(r.facing_yaw, Vector3d::UnitZ()).toRotationMatrix();
  const Matrix3d to_arm_dir = Mli * yaw;  // Blender-world source direction -> armature space
  const Vector3d fwd_arm = (Mli * forward).normalized();

  const Vector3d p0 = to_blender(src(0, kPelvis));
  // World: the clip's own origin on the world origin; otherwise its start pelvis on the rig's.
  const bool world_start = opt.start == Start::World;
  const Vector3d base(world_start ? 0.0 : p0.x(), world_start ? 0.0 : p0.y(), r.source_floor);
  const Vector3d anchor(world_start ? 0.0 : pelvis_w.x(), world_start ? 0.0 : pelvis_w.y(), floor);
  r.source_world.resize(static_cast<size_t>(T) * kJoints * 3);
  for (int t = 0; t < T; ++t) {
    for (int j = 0; j < kJoints; ++j) {
      const Vector3d w = anchor + s * (yaw * (to_blender(src(t, j)) - base));
      std::copy(w.data(), w.data() + 3, &r.source_world[(size_t(t) * kJoints + j) * 3]);
    }
  }
  // Root trajectory (world) per mode.
  std::vector<Vector3d> horiz(T), root(T);
  for (int t = 0; t < T; ++t) {
    const Vector3d w = Eigen::Map<const Vector3d>(&r.source_world[size_t(t) * kJoints * 3]);
    horiz[t] = Vector3d(w.x() - anchor.x(), w.y() - anchor.y(), 0.0);
    root[t] = w;
  }
  if (opt.root_mode == RootMode::InPlace) {
    horiz = remove_drift(horiz, static_cast<int>(std::lround(opt.fps * 0.5)));
  }
  for (int t = 0; t < T; ++t) {
    if (opt.root_mode == RootMode::Vertical) horiz[t].setZero();
    root[t] = Vector3d(anchor.x() + horiz[t].x(), anchor.y() + horiz[t].y(), root[t].z());
  }
  const bool object_root = opt.root_target == RootTarget::Object;
  r.object_offset.assign(static_cast<size_t>(T) * 3, 0.0);

  // ---- per-frame joint rotations (armature space, rest -> pose) and virtual positions ----
  std::vector<JointPose> poses(T);
  const Vector3d rest_shoulders = p.rest[kLShoulder] - p.rest[kRShoulder];
  for (int t = 0; t < T; ++t) {
    JointPose& jp = poses[t];
    auto dir = [&](int a, int b) -> Vector3d {
      return to_arm_dir * to_blender(src(t, b) - src(t, a));
    };
    const Vector3d shoulders = dir(kRShoulder, kLShoulder);
    for (int j = 0; j < kJoints; ++j) {
      jp.G[j] = Matrix3d::Identity();
      if (!p.usable[j]) continue;
      const Matrix3d gp = p.parent[j] >= 0 ? jp.G[p.parent[j]] : Matrix3d::Identity();
      const auto& kids = p.children[j];
      if (kids.empty() || p.map[j] < 0) {
        jp.G[j] = gp;  // a leaf keeps its parent's rotation (its twist is not observed)
        continue;
      }
      const int c0 = p.primary[j];
      const Vector3d a0 = p.rest[c0] - p.rest[j];
      const Vector3d b0 = dir(j, c0);
      Matrix3d g;
      if (kids.size() >= 2) {
        std::vector<Vector3d> a, b;
        for (int c : kids) {
          a.push_back(p.rest[c] - p.rest[j]);
          b.push_back(dir(j, c));
        }
        g = procrustes(a, b, std::vector<double>(kids.size(), 1.0));
        g = swing(g * a0, b0) * g;  // the main-chain child exactly, the rest sets the twist
      } else if (j == kPelvis) {
        g = frame_rotation(a0, p.rest[kLHip] - p.rest[kRHip], b0, dir(kRHip, kLHip));
      } else if (j == kSpine1 || j == kSpine2 || j == kSpine3 || j == kNeck) {
        g = frame_rotation(a0, rest_shoulders, b0, shoulders);
      } else if (j == kLHip || j == kRHip || j == kLKnee || j == kRKnee || j == kLShoulder ||
                 j == kRShoulder || j == kLElbow || j == kRElbow) {
        // Limb plane root-middle-end; the rig's rest hinge is taken as bending forward (arms) or
        // backward (legs), so straight T-pose limbs have a defined hinge too.
        const bool leg = j == kLHip || j == kRHip || j == kLKnee || j == kRKnee;
        const bool left_side = j == kLHip || j == kLKnee || j == kLShoulder || j == kLElbow;
        const int root_j =
            leg ? (left_side ? kLHip : kRHip) : (left_side ? kLShoulder : kRShoulder);
        const int mid_j = leg ? (left_side ? kLKnee : kRKnee) : (left_side ? kLElbow : kRElbow);
        const int end_j = leg ? (left_side ? kLAnkle : kRAnkle) : (left_side ? kLWrist : kRWrist);
        const Vector3d upper_rest = p.rest[mid_j] - p.rest[root_j];
        const Vector3d n_rest = upper_rest.cross(leg ? Vector3d(-fwd_arm) : fwd_arm);
        const Vector3d u = dir(root_j, mid_j), l = dir(mid_j, end_j);
        const Vector3d n_src = u.cross(l);
        const double sine = n_src.norm() / std::max(1e-12, u.norm() * l.norm());
        const Matrix3d g_min = swing(gp * a0, b0) * gp;
        const double w = smoothstep((sine - 0.05) / 0.15);
        if (w <= 0.0) {
          g = g_min;
        } else {
          const Matrix3d g_plane = frame_rotation(a0, n_rest, b0, n_src);
          g = Quaterniond(g_min).slerp(w, Quaterniond(g_plane)).toRotationMatrix();
        }
      } else {
        g = swing(gp * a0, b0) * gp;  // collars, feet: the least rotation from the parent
      }
      jp.G[j] = g;
    }
    jp.pos[kPelvis] = object_root ? p.rest[kPelvis] : to_armature(root[t]);
    for (int j = 1; j < kJoints; ++j) {
      if (!p.usable[j]) continue;
      const int a = p.parent[j];
      jp.pos[j] = jp.pos[a] + jp.G[a] * (p.rest[j] - p.rest[a]);
    }
    const Vector3d off =
        object_root ? Vector3d(root[t] - world(p.rest[kPelvis])) : Vector3d::Zero();
    std::copy(off.data(), off.data() + 3, &r.object_offset[size_t(t) * 3]);
  }

  // ---- ground: one constant height offset so the target's lower toe is, over the clip, as high
  // above its floor as the source's (scaled); the pelvis's vertical motion stays exactly scaled.
  {
    std::vector<double> gap(T);
    for (int t = 0; t < T; ++t) {
      const Vector3d off = Eigen::Map<const Vector3d>(&r.object_offset[size_t(t) * 3]);
      const double tgt =
          std::min(world(poses[t].pos[kLFoot]).z(), world(poses[t].pos[kRFoot]).z()) + off.z() -
          floor;
      const double src_h = std::min(src(t, kLFoot).y(), src(t, kRFoot).y()) - r.source_floor;
      gap[t] = s * src_h - tgt;
    }
    std::nth_element(gap.begin(), gap.begin() + T / 2, gap.end());
    const double lift = gap[T / 2];
    const Vector3d lift_arm = Mli * Vector3d(0, 0, lift);
    for (int t = 0; t < T; ++t) {
      root[t].z() += lift;
      if (object_root) {
        r.object_offset[size_t(t) * 3 + 2] += lift;
      } else {
        for (int j = 0; j < kJoints; ++j) poses[t].pos[j] += lift_arm;
      }
    }
  }

  // ---- foot locking on the target ----
  const FootLockInput fl{joints, p, opt, M, r.object_offset, r.source_floor, r.target_floor, s};
  FootLockReport rep = lock_feet(fl, poses);
  r.foot_skate_source = rep.skate_source;
  r.foot_skate_before = rep.skate_before;
  r.foot_skate_after = rep.skate_after;
  r.foot_lock_applied = rep.applied;
  r.leg_change_mean_deg = rep.leg_change_mean_deg;
  r.leg_change_max_deg = rep.leg_change_max_deg;
  r.lock_frames_limited = rep.frames_limited;
  r.contacts = std::move(rep.contacts);

  // ---- bones: local rotations (Rrest^T Gparent^T G Rrest) and placed locations ----
  r.rotations.assign(static_cast<size_t>(T) * nb * 4, 0.0);
  r.locations.assign(static_cast<size_t>(T) * nb * 3, 0.0);
  r.animated = p.animated;
  r.located.assign(nb, 0);
  r.joints_world.assign(static_cast<size_t>(T) * kJoints * 3, std::nan(""));
  std::vector<Matrix3d> gb(nb);
  std::vector<Vector3d> hb(nb);
  std::vector<Quaterniond> prev(nb, Quaterniond::Identity());
  for (int t = 0; t < T; ++t) {
    const JointPose& jp = poses[t];
    for (int b = 0; b < nb; ++b) {
      const RigBone& bone = rig.bones[b];
      const Matrix3d rr = bone.rest.block<3, 3>(0, 0);
      const Vector3d rh = bone.rest.block<3, 1>(0, 3);
      const int par = bone.parent;
      const Matrix3d gpar = par >= 0 ? gb[par] : Matrix3d::Identity();
      const Vector3d h0 =
          par >= 0 ? Vector3d(hb[par] + gpar * (rh - rig.bones[par].rest.block<3, 1>(0, 3))) : rh;
      const int j = p.bone_joint[b];
      // Rotations are relative to the parent's pose, or to nothing without inherited rotation.
      const Matrix3d grel = bone.inherit_rotation ? gpar : Matrix3d::Identity();
      gb[b] = j >= 0 ? jp.G[j] : grel;
      hb[b] = h0;
      if (j >= 0 && p.placed[b] && !(j == kPelvis && object_root)) {
        hb[b] = jp.pos[j];
        const Vector3d loc = rr.transpose() * grel.transpose() * (jp.pos[j] - h0);
        std::copy(loc.data(), loc.data() + 3, &r.locations[(size_t(t) * nb + b) * 3]);
        r.located[b] = 1;
      }
      Quaterniond q(rr.transpose() * grel.transpose() * gb[b] * rr);
      q.normalize();
      if (t > 0 && q.dot(prev[b]) < 0) q.coeffs() = -q.coeffs();  // hemisphere continuity
      prev[b] = q;
      double* out = &r.rotations[(size_t(t) * nb + b) * 4];
      out[0] = q.w();
      out[1] = q.x();
      out[2] = q.y();
      out[3] = q.z();
    }
    const Vector3d off = Eigen::Map<const Vector3d>(&r.object_offset[size_t(t) * 3]);
    for (int j = 0; j < kJoints; ++j) {
      if (!p.usable[j]) continue;
      const Vector3d w = world(jp.pos[j]) + off;
      std::copy(w.data(), w.data() + 3, &r.joints_world[(size_t(t) * kJoints + j) * 3]);
    }
  }
  return r;
}

}  // namespace motionclr::retarget
