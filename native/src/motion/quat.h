// Quaternion helpers in HumanML3D's conventions: (w, x, y, z), Hamilton product, rotation by
// v + 2 (w (u x v) + u x (u x v)). Written out explicitly (instead of Eigen::Quaterniond)
// so every formula is the one the dataset was built with, which the golden tests need.
#pragma once
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>

namespace motionclr::motion {

using V3 = Eigen::Vector3d;
using M3 = Eigen::Matrix3d;

struct Quat {
  double w = 1, x = 0, y = 0, z = 0;
  V3 vec() const { return V3(x, y, z); }
};

inline Quat qmul(const Quat& a, const Quat& b) {
  return {
      a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z, a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
      a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x, a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w};
}

// HumanML3D's qinv is the conjugate (all its quaternions are unit).
inline Quat qinv(const Quat& q) { return {q.w, -q.x, -q.y, -q.z}; }

inline V3 qrot(const Quat& q, const V3& v) {
  const V3 u = q.vec();
  const V3 uv = u.cross(v);
  const V3 uuv = u.cross(uv);
  return v + 2.0 * (q.w * uv + uuv);
}

inline Quat qnormalize(const Quat& q) {
  const double n = std::sqrt(q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z);
  return {q.w / n, q.x / n, q.y / n, q.z / n};
}

// Shortest rotation taking direction a to direction b (qbetween): w = |a||b| + a.b, v = a x b,
// normalised. Antiparallel inputs have no unique answer; HumanML3D would produce NaN there, we
// turn by 180 degrees about an axis perpendicular to a so results stay finite.
// A zero-length input (coincident joints) gives the identity.
inline Quat qbetween(const V3& a, const V3& b) {
  const V3 v = a.cross(b);
  const double ab = std::sqrt(a.squaredNorm() * b.squaredNorm());
  if (!(ab > 0.0)) return {};
  const double w = ab + a.dot(b);
  const double n2 = w * w + v.squaredNorm();
  if (!(n2 > 1e-24 * ab * ab)) {
    V3 axis = std::fabs(a.x()) < 0.9 * a.norm() ? a.cross(V3::UnitX()) : a.cross(V3::UnitY());
    axis.normalize();
    return {0.0, axis.x(), axis.y(), axis.z()};
  }
  return qnormalize({w, v.x(), v.y(), v.z()});
}

// Rotation matrix of a (not necessarily unit) quaternion, as quaternion_to_matrix does it.
inline M3 qmatrix(const Quat& q) {
  const double r = q.w, i = q.x, j = q.y, k = q.z;
  const double s = 2.0 / (r * r + i * i + j * j + k * k);
  M3 m;
  m << 1 - s * (j * j + k * k), s * (i * j - k * r), s * (i * k + j * r), s * (i * j + k * r),
      1 - s * (i * i + k * k), s * (j * k - i * r), s * (i * k - j * r), s * (j * k + i * r),
      1 - s * (i * i + j * j);
  return m;
}

}  // namespace motionclr::motion
