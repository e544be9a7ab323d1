// Closed-form rotation building blocks of the retargeter: swing, two-vector frames, Kabsch and
// analytic two-bone IK. Everything is double precision; inputs need not be normalised.
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>

#include "motionclr/retarget.h"

namespace motionclr::retarget {

using Eigen::Matrix3d;
using Eigen::Vector3d;

namespace {

// M_PI is POSIX, not C++: MSVC has it only with _USE_MATH_DEFINES.
constexpr double kPi = 3.14159265358979323846;

// Any unit vector perpendicular to v (v non-zero).
Vector3d perpendicular(const Vector3d& v) {
  const Vector3d other = std::fabs(v.x()) < 0.9 * v.norm() ? Vector3d::UnitX() : Vector3d::UnitY();
  return v.cross(other).normalized();
}

}  // namespace

Matrix3d swing(const Vector3d& a, const Vector3d& b) {
  const double na = a.norm(), nb = b.norm();
  if (!(na > 0.0) || !(nb > 0.0)) return Matrix3d::Identity();
  const Vector3d u = a / na, v = b / nb;
  const double c = std::clamp(u.dot(v), -1.0, 1.0);
  if (c < -1.0 + 1e-12) {
    // Opposite directions: any half turn about an axis perpendicular to a does it.
    const Vector3d axis = perpendicular(u);
    return Eigen::AngleAxisd(kPi, axis).toRotationMatrix();
  }
  // Quaternion (1 + c, u x v) normalised: numerically stable for small angles.
  Eigen::Quaterniond q(1.0 + c, 0, 0, 0);
  q.vec() = u.cross(v);
  q.normalize();
  return q.toRotationMatrix();
}

namespace {

// Orthonormal frame [p, s, p x s] from a primary direction and a secondary hint; when the hint is
// (nearly) parallel to the primary, an arbitrary perpendicular is used.
Matrix3d frame(const Vector3d& primary, const Vector3d& secondary) {
  const Vector3d p = primary.normalized();
  Vector3d s = secondary - secondary.dot(p) * p;
  s = s.norm() > 1e-12 * std::max(1.0, secondary.norm()) ? s.normalized() : perpendicular(p);
  Matrix3d f;
  f.col(0) = p;
  f.col(1) = s;
  f.col(2) = p.cross(s);
  return f;
}

}  // namespace

Matrix3d frame_rotation(const Vector3d& a1, const Vector3d& a2, const Vector3d& b1,
                        const Vector3d& b2) {
  if (!(a1.norm() > 0.0) || !(b1.norm() > 0.0)) return Matrix3d::Identity();
  return frame(b1, b2) * frame(a1, a2).transpose();
}

Matrix3d procrustes(const std::vector<Vector3d>& a, const std::vector<Vector3d>& b,
                    const std::vector<double>& w) {
  Matrix3d h = Matrix3d::Zero();
  for (size_t i = 0; i < a.size() && i < b.size(); ++i) {
    const double na = a[i].norm(), nb = b[i].norm();
    if (!(na > 0.0) || !(nb > 0.0)) continue;
    const double wi = i < w.size() ? w[i] : 1.0;
    h += wi * (a[i] / na) * (b[i] / nb).transpose();
  }
  // R = V diag(1, 1, det(V U^T)) U^T maximises trace(R H); the sign flip on the smallest singular
  // value turns a reflection into the closest proper rotation.
  Eigen::JacobiSVD<Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Matrix3d& u = svd.matrixU();
  const Matrix3d& v = svd.matrixV();
  Matrix3d d = Matrix3d::Identity();
  d(2, 2) = (v * u.transpose()).determinant() < 0 ? -1.0 : 1.0;
  return v * d * u.transpose();
}

Vector3d two_bone_ik(const Vector3d& r, const Vector3d& m, const Vector3d& e, const Vector3d& t) {
  const double l1 = (m - r).norm(), l2 = (e - m).norm();
  Vector3d to = t - r;
  double d = to.norm();
  if (!(l1 > 0.0) || !(l2 > 0.0)) return m;
  // Reachable distances only; a tiny margin keeps the knee direction defined.
  const double lo = std::fabs(l1 - l2) + 1e-9 * (l1 + l2), hi = (l1 + l2) * (1.0 - 1e-9);
  const Vector3d u = d > 0.0 ? Vector3d(to / d) : Vector3d((e - r).normalized());
  d = std::clamp(d, lo, hi);
  // Pole: the old middle joint's offset from the root-target line.
  Vector3d pole = (m - r) - (m - r).dot(u) * u;
  if (pole.norm() < 1e-9 * l1) pole = perpendicular(u);
  pole.normalize();
  const double ca = std::clamp((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d), -1.0, 1.0);
  const double sa = std::sqrt(std::max(0.0, 1.0 - ca * ca));
  return r + l1 * (ca * u + sa * pole);
}

double foot_skate_ratio(const std::vector<double>& feet, int frames, int up, double floor,
                        double height, double speed) {
  if (frames < 2) return 0.0;
  const int h0 = 0, h1 = up == 1 ? 2 : 1;  // the two horizontal axes (x and the other one)
  int skating = 0;
  for (int t = 1; t < frames; ++t) {
    for (int f = 0; f < 2; ++f) {
      const double* p = &feet[(static_cast<size_t>(t) * 2 + f) * 3];
      const double* q = &feet[(static_cast<size_t>(t - 1) * 2 + f) * 3];
      const double v = std::hypot(p[h0] - q[h0], p[h1] - q[h1]);
      if (p[up] - floor < height && v > speed) ++skating;
    }
  }
  return static_cast<double>(skating) / (2.0 * (frames - 1));
}

}  // namespace motionclr::retarget
