// Foot locking on the target rig, with the least change to the generated legs. Contacts come
// from the source (toe low and slow). Outside contacts the legs are left as retargeted (a foot
// lower over the floor than the source's is only lifted to the source's toe clearance).
// During a contact the ankle is held on a pin path fitted to the retargeted ankle itself (its
// mean, or a line creeping no faster than Options::lock_creep), entry and exit are blended with
// a smoothstep, and the hip and knee are re-solved with analytic two-bone IK (pole from the
// original knee), so bone lengths stay exact and the foot keeps its retargeted orientation. The
// root path is already scaled to the rig's leg length (retarget.cpp), so the slide left for the
// IK to absorb is only the source's own stance slide, not a stride mismatch.
#include "retarget/foot_lock.h"

#include <algorithm>
#include <cmath>

namespace motionclr::retarget {

using Eigen::Matrix3d;
using Eigen::Vector3d;

namespace {

double angle_deg(const Vector3d& a, const Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) * 180.0 / 3.14159265358979323846;
}

double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3.0 - 2.0 * x);
}

struct Leg {
  int hip, knee, ankle, toe;
};
constexpr Leg kLegs[2] = {{kLHip, kLKnee, kLAnkle, kLFoot}, {kRHip, kRKnee, kRAnkle, kRFoot}};

// Rotation taking the bent limb (root->mid, mid->end) onto a new one, preserving the hinge when
// both are bent; the least rotation of each segment when either is straight.
void hinge_update(const Vector3d& u0, const Vector3d& l0, const Vector3d& u1, const Vector3d& l1,
                  Matrix3d& c_upper, Matrix3d& c_lower) {
  const Vector3d n0 = u0.cross(l0), n1 = u1.cross(l1);
  const double s0 = n0.norm() / (u0.norm() * l0.norm()), s1 = n1.norm() / (u1.norm() * l1.norm());
  if (s0 > 1e-4 && s1 > 1e-4) {
    c_upper = frame_rotation(u0, n0, u1, n1);
    c_lower = frame_rotation(l0, n0, l1, n1);
  } else {
    c_upper = swing(u0, u1);
    c_lower = swing(c_upper * l0, l1) * c_upper;
  }
}

}  // namespace

FootLockReport lock_feet(const FootLockInput& in, std::vector<JointPose>& poses) {
  FootLockReport rep;
  const int T = static_cast<int>(poses.size());
  const Prepared& p = in.prep;
  const Eigen::Matrix4d& M = in.object_matrix;
  const Matrix3d Ml = M.block<3, 3>(0, 0);
  const Eigen::Matrix4d Minv = M.inverse();
  const double per_frame = 20.0 / in.opt.fps;  // thresholds are given per frame at 20 fps
  auto world = [&](int t, const Vector3d& a) -> Vector3d {
    return Ml * a + M.block<3, 1>(0, 3) + Eigen::Map<const Vector3d>(&in.object_offset[t * 3]);
  };
  auto feet_world = [&]() {
    std::vector<double> f(static_cast<size_t>(T) * 6);
    for (int t = 0; t < T; ++t) {
      for (int k = 0; k < 2; ++k) {
        const Vector3d w = world(t, poses[t].pos[kLegs[k].toe]);
        std::copy(w.data(), w.data() + 3, &f[(size_t(t) * 2 + k) * 3]);
      }
    }
    return f;
  };
  const double s = in.scale;
  const double skate_h = in.opt.skate_height * s, skate_v = in.opt.skate_speed * s * per_frame;

  std::vector<double> src_feet(static_cast<size_t>(T) * 6);
  for (int t = 0; t < T; ++t) {
    for (int k = 0; k < 2; ++k) {
      for (int c = 0; c < 3; ++c) {
        src_feet[(size_t(t) * 2 + k) * 3 + c] = in.joints(t, kLegs[k].toe * 3 + c);
      }
    }
  }
  rep.skate_source = foot_skate_ratio(src_feet, T, 1, in.source_floor, in.opt.skate_height,
                                      in.opt.skate_speed * per_frame);
  rep.skate_before = foot_skate_ratio(feet_world(), T, 2, in.target_floor, skate_h, skate_v);

  // Contacts from the source: toe below the height threshold and slow horizontally.
  rep.contacts.assign(static_cast<size_t>(T) * 2, 0);
  for (int k = 0; k < 2; ++k) {
    for (int t = 0; t < T; ++t) {
      const int a = t > 0 ? t - 1 : std::min(1, T - 1), b = t > 0 ? t : 0;
      const double* pa = &src_feet[(size_t(a) * 2 + k) * 3];
      const double* pb = &src_feet[(size_t(b) * 2 + k) * 3];
      const double v = std::hypot(pb[0] - pa[0], pb[2] - pa[2]);
      const double h = src_feet[(size_t(t) * 2 + k) * 3 + 1] - in.source_floor;
      rep.contacts[size_t(t) * 2 + k] =
          h < in.opt.contact_height && v < in.opt.contact_speed * per_frame;
    }
  }
  const bool run = in.opt.foot_lock && in.opt.root_mode == RootMode::Full;
  if (!run) {
    rep.skate_after = rep.skate_before;
    return rep;
  }
  rep.applied = true;
  const int blend = std::max(0, in.opt.blend_frames);
  // The pinned foot may creep this far per frame (world units): a foot that the source slides
  // steadily keeps a fraction of that slide instead of bending the leg by all of it.
  const double creep = std::max(0.0, in.opt.lock_creep) * s * per_frame;
  double dev_sum = 0, dev_max = 0;
  long dev_n = 0;
  for (int k = 0; k < 2; ++k) {
    const Leg& leg = kLegs[k];
    // Contact runs [begin, end].
    std::vector<std::array<int, 2>> runs;
    for (int t = 0; t < T; ++t) {
      if (!rep.contacts[size_t(t) * 2 + k]) continue;
      if (!runs.empty() && runs.back()[1] == t - 1) {
        runs.back()[1] = t;
      } else {
        runs.push_back({t, t});
      }
    }
    // The unpinned goal of every frame is the retargeted ankle itself (world), so a leg outside
    // a contact and its blends is exactly the generated motion (no re-aiming by the leg ratio:
    // on other leg proportions that bent every frame of the leg).
    // The pin holds the TOE, the point the contacts are detected on: while the heel lifts and the
    // foot rolls over the toe the ankle moves a lot, so pinning the ankle would fight the roll.
    std::vector<Vector3d> free_goal(T);
    for (int t = 0; t < T; ++t) free_goal[t] = world(t, poses[t].pos[leg.toe]);
    // Each contact's pin path: the straight line nearest (least squares) to the retargeted
    // ankle over the contact, its horizontal speed capped at `creep` (0: a fixed point, the
    // mean). Capping a least-squares slope's length is the exact optimum under that cap, so the
    // pin stays as close to the generated ankle, and the leg as close to the generated leg, as
    // the pin allows. Height is left to the motion (the metric and the eye judge sliding).
    std::vector<Vector3d> pin_c, pin_v;
    std::vector<double> pin_tm;
    for (const auto& ru : runs) {
      const int n = ru[1] - ru[0] + 1;
      const double tm = 0.5 * (ru[0] + ru[1]);
      Vector3d c = Vector3d::Zero(), v = Vector3d::Zero();
      for (int t = ru[0]; t <= ru[1]; ++t) c += free_goal[t];
      c /= double(n);
      double tt = 0;
      for (int t = ru[0]; t <= ru[1]; ++t) {
        v += (t - tm) * (free_goal[t] - c);
        tt += (t - tm) * (t - tm);
      }
      v = tt > 0 ? Vector3d(v / tt) : Vector3d::Zero();
      v.z() = 0;
      if (v.norm() > creep) v *= creep / v.norm();
      pin_c.push_back(c);
      pin_v.push_back(v);
      pin_tm.push_back(tm);
    }
    for (int t = 0; t < T; ++t) {
      double w = 0;
      Vector3d pin = free_goal[t];
      for (size_t q = 0; q < runs.size(); ++q) {
        const int d = t < runs[q][0] ? runs[q][0] - t : (t > runs[q][1] ? t - runs[q][1] : 0);
        if (d > blend) continue;
        const double wq = 1.0 - smoothstep(double(d) / double(blend + 1));
        if (wq > w) {
          w = wq;
          const int tc = std::clamp(t, runs[q][0], runs[q][1]);  // blends hold the end's pin
          pin = pin_c[q] + (tc - pin_tm[q]) * pin_v[q];
        }
      }
      JointPose& jp = poses[t];
      // Off the contacts a foot that passes lower over the floor than the source's (the rig's
      // fixed bone lengths against the generated ones, which drift frame to frame) is lifted to
      // the source's clearance, never lowered: a low fast foot is what reads as skating.
      const double clear = in.target_floor + s * (in.joints(t, leg.toe * 3 + 1) - in.source_floor);
      const double lift =
          in.opt.lock_lift ? (1.0 - w) * std::max(0.0, clear - free_goal[t].z()) : 0.0;
      if (w <= 0.0 && lift <= 1e-9) continue;  // the leg is left exactly as generated
      const Vector3d H = jp.pos[leg.hip], K = jp.pos[leg.knee], A = jp.pos[leg.ankle];
      Matrix3d c_upper, c_lower;
      // The leg with the toe moved the share f of the way to its pin: thigh and shin rotations
      // and the larger of their turns (degrees).
      auto solve = [&](double f) {
        Vector3d toe_w = free_goal[t] + f * w * (pin - free_goal[t]);
        toe_w.z() = free_goal[t].z() + lift;
        const Vector3d toe_goal =
            Minv.block<3, 3>(0, 0) *
                (toe_w - Eigen::Map<const Vector3d>(&in.object_offset[t * 3])) +
            Minv.block<3, 1>(0, 3);
        // The foot keeps its orientation, so the ankle goal is the toe goal less the foot.
        const Vector3d goal = toe_goal - (jp.pos[leg.toe] - A);
        const Vector3d K1 = two_bone_ik(H, K, A, goal);
        const Vector3d A1 = K1 + (A - K).norm() * (goal - K1).normalized();
        hinge_update(K - H, A - K, K1 - H, A1 - K1, c_upper, c_lower);
        return std::max(angle_deg(K - H, c_upper * (K - H)), angle_deg(A - K, c_lower * (A - K)));
      };
      // The full pin first: its rotations are the ones applied unless the limit cuts it short.
      const double full_turn = solve(1.0);
      const double cap = in.opt.lock_max_leg_change;
      if (cap > 0.0 && full_turn > cap) {
        // The turn grows with the share of the way to the pin: bisect for the largest share
        // within the limit (12 halvings: 1/4096 of the way, far below a millimetre).
        double lo = 0.0, hi = 1.0;
        for (int it = 0; it < 12; ++it) {
          const double mid = 0.5 * (lo + hi);
          (solve(mid) > cap ? hi : lo) = mid;
        }
        solve(lo);
        ++rep.frames_limited;
      }
      jp.G[leg.hip] = c_upper * jp.G[leg.hip];
      jp.G[leg.knee] = c_lower * jp.G[leg.knee];
      // The ankle keeps its orientation; the toe moves rigidly with it.
      const Vector3d toe_off = jp.pos[leg.toe] - A;
      jp.pos[leg.knee] = H + jp.G[leg.hip] * (p.rest[leg.knee] - p.rest[leg.hip]);
      jp.pos[leg.ankle] =
          jp.pos[leg.knee] + jp.G[leg.knee] * (p.rest[leg.ankle] - p.rest[leg.knee]);
      jp.pos[leg.toe] = jp.pos[leg.ankle] + toe_off;
      // How far the lock turned the thigh and the shin from the generated leg (degrees).
      for (const auto& [a0, a1] : {std::pair<Vector3d, Vector3d>{K - H, jp.pos[leg.knee] - H},
                                   {A - K, jp.pos[leg.ankle] - jp.pos[leg.knee]}}) {
        const double deg = angle_deg(a0, a1);
        dev_sum += deg;
        dev_max = std::max(dev_max, deg);
      }
    }
  }
  // Every leg bone of every frame counts (unchanged ones as 0): the mean over the take.
  dev_n = 4L * T;
  rep.leg_change_mean_deg = dev_n > 0 ? dev_sum / double(dev_n) : 0.0;
  rep.leg_change_max_deg = dev_max;
  rep.skate_after = foot_skate_ratio(feet_world(), T, 2, in.target_floor, skate_h, skate_v);
  return rep;
}

}  // namespace motionclr::retarget
