// Rig validation, bone-map resolution (chains filled by arc length) and the mapped-joint tree.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>

#include "motion/skeleton.h"
#include "retarget/prepared.h"

namespace motionclr::retarget {

using Eigen::Vector3d;

const std::array<const char*, kJoints> kJointLabels = {
    "pelvis",     "left_hip",    "right_hip",    "spine1",     "left_knee",     "right_knee",
    "spine2",     "left_ankle",  "right_ankle",  "spine3",     "left_foot",     "right_foot",
    "neck",       "left_collar", "right_collar", "head",       "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist",   "right_wrist"};
const std::array<int, kJoints> kJointParents = motion::kParents;

const char* joint_name(int joint) {
  if (joint < 0 || joint >= kJoints) throw Error("joint index out of range");
  return kJointLabels[joint];
}

namespace {

constexpr std::array<int, 13> kRequired = {kPelvis, kLHip,   kRHip,      kLKnee,     kRKnee,
                                           kLAnkle, kRAnkle, kLShoulder, kRShoulder, kLElbow,
                                           kRElbow, kLWrist, kRWrist};

Vector3d head(const Rig& rig, int b) { return rig.bones[b].rest.block<3, 1>(0, 3); }

std::string fixed(double v, int digits) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.*g", digits, v);
  return buf;
}

// The rest matrix with its axes made exactly orthonormal. The bone axis (Y, head -> tail) is kept
// as it is, because it is the one axis the rig's geometry fixes; Z is made perpendicular to it and
// X completes the right-handed frame.
Eigen::Matrix3d orthonormalised(const Eigen::Matrix3d& r) {
  const Vector3d y = r.col(1).normalized();
  const Vector3d z = (r.col(2) - r.col(2).dot(y) * y).normalized();
  Eigen::Matrix3d out;
  out.col(0) = y.cross(z);
  out.col(1) = y;
  out.col(2) = z;
  return out;
}

}  // namespace

double rest_deviation(const Eigen::Matrix3d& r) {
  return (r.transpose() * r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
}

Rig conditioned_rig(const Rig& in, double* max_corrected) {
  if (in.bones.empty()) throw Error("the armature has no bones");
  Rig rig = in;
  double worst = 0.0;
  for (size_t b = 0; b < rig.bones.size(); ++b) {
    RigBone& bone = rig.bones[b];
    if (bone.parent >= static_cast<int>(b) || bone.parent < -1) {
      throw Error("bone \"" + bone.name + "\" has parent index " + std::to_string(bone.parent) +
                  "; parents must come before their children");
    }
    if (!bone.rest.allFinite() || !bone.tail.allFinite()) {
      throw Error("bone \"" + bone.name + "\" has a non-finite rest matrix");
    }
    const Eigen::Matrix3d r = bone.rest.block<3, 3>(0, 0);
    const double dev = rest_deviation(r);
    if (dev > kRestTolerance) {
      throw Error("bone \"" + bone.name +
                  "\" has a rest matrix that is not a rotation: its axes are off orthonormal by " +
                  fixed(dev, 3) + " (sheared or scaled; up to " + fixed(kRestTolerance, 3) +
                  " is importer noise and is corrected)");
    }
    if (r.determinant() < 0.0) {
      throw Error("bone \"" + bone.name + "\" has a mirrored rest matrix (determinant " +
                  fixed(r.determinant(), 3) + ")");
    }
    bone.rest.block<3, 3>(0, 0) = orthonormalised(r);
    worst = std::max(worst, dev);
  }
  const Eigen::Matrix3d m = rig.object_matrix.block<3, 3>(0, 0);
  if (!rig.object_matrix.allFinite() || !(std::fabs(m.determinant()) > 1e-12)) {
    throw Error("the armature object's matrix is singular (zero scale?)");
  }
  if (max_corrected != nullptr) *max_corrected = worst;
  return rig;
}

namespace {

bool is_ancestor(const Rig& rig, int ancestor, int b) {
  for (int p = rig.bones[b].parent; p >= 0; p = rig.bones[p].parent) {
    if (p == ancestor) return true;
  }
  return false;
}

// Bones strictly between `top` and `bottom` on bottom's parent path, top side first (empty when
// top is not an ancestor of bottom).
std::vector<int> path_between(const Rig& rig, int top, int bottom) {
  std::vector<int> path;
  for (int p = rig.bones[bottom].parent; p >= 0 && p != top; p = rig.bones[p].parent) {
    path.push_back(p);
  }
  if (!is_ancestor(rig, top, bottom)) return {};
  std::reverse(path.begin(), path.end());
  return path;
}

// Normalised arc-length position of each point of a polyline (0 at the first, 1 at the last).
std::vector<double> arc_positions(const std::vector<Vector3d>& pts) {
  std::vector<double> s(pts.size(), 0.0);
  for (size_t i = 1; i < pts.size(); ++i) s[i] = s[i - 1] + (pts[i] - pts[i - 1]).norm();
  const double total = s.empty() ? 0.0 : s.back();
  for (double& v : s) v = total > 0.0 ? v / total : 0.0;
  return s;
}

// Assigns unmapped spine joints to unused bones by arc length, gap by gap: the joints between two
// mapped ones of the chain pelvis-spine1-spine2-spine3-neck (or head) take bones that lie between
// those two bones, so the filled chain keeps the rig's hierarchy order. With at least as many
// bones as joints each joint takes the nearest bone in order; with fewer, each bone the nearest
// joint.
void fill_spine(const Rig& rig, BoneMap& map, std::vector<char>& used) {
  const int last = map[kNeck] >= 0 ? kNeck : kHead;
  const std::array<int, 5> chain = {kPelvis, kSpine1, kSpine2, kSpine3, last};
  // The source's rest arc length of each chain joint from the pelvis.
  std::array<double, 5> arc{};
  for (int k = 1; k < 5; ++k) {
    double len = 0;
    for (int j = chain[k]; j != chain[k - 1] && j > 0; j = kJointParents[j]) {
      const auto& o = motion::kTargetOffsets[j];
      len += Vector3d(o[0], o[1], o[2]).norm();
      if (kJointParents[j] == chain[k - 1]) break;
    }
    arc[k] = arc[k - 1] + len;
  }
  int top = 0;
  for (int k = 1; k < 5; ++k) {
    if (map[chain[k]] < 0) continue;
    if (k - top > 1) {
      const int tb = map[chain[top]], bb = map[chain[k]];
      std::vector<int> bones;
      // A bone that starts where a neighbour starts (a mocap skeleton's zero-offset joint, such
      // as cgspeed's CMU "Neck" on "Spine1") cannot stand for a joint: its segment has no length.
      const double eps = 1e-6 * (head(rig, bb) - head(rig, tb)).norm();
      Vector3d previous = head(rig, tb);
      for (int b : path_between(rig, tb, bb)) {
        const Vector3d h = head(rig, b);
        if (!used[b] && (h - previous).norm() > eps && (h - head(rig, bb)).norm() > eps) {
          bones.push_back(b);
          previous = h;
        }
      }
      std::vector<int> joints;
      for (int q = top + 1; q < k; ++q) joints.push_back(q);
      // Normalised positions inside the gap, source and target.
      std::vector<double> u, v;
      for (int q : joints) u.push_back((arc[q] - arc[top]) / (arc[k] - arc[top]));
      std::vector<Vector3d> pts{head(rig, tb)};
      for (int b : bones) pts.push_back(head(rig, b));
      pts.push_back(head(rig, bb));
      const std::vector<double> pos = arc_positions(pts);
      for (size_t i = 0; i < bones.size(); ++i) v.push_back(pos[i + 1]);
      auto assign = [&](size_t q, size_t i) {
        map[chain[joints[q]]] = bones[i];
        used[bones[i]] = 1;
      };
      if (!bones.empty() && bones.size() >= joints.size()) {
        size_t next = 0;
        for (size_t q = 0; q < joints.size(); ++q) {
          size_t best = next;
          const size_t end = bones.size() - (joints.size() - q);  // leave bones for later joints
          for (size_t i = next; i <= end; ++i) {
            if (std::fabs(v[i] - u[q]) < std::fabs(v[best] - u[q])) best = i;
          }
          assign(q, best);
          next = best + 1;
        }
      } else if (!bones.empty()) {
        size_t next = 0;
        for (size_t i = 0; i < bones.size(); ++i) {
          size_t best = next;
          const size_t end = joints.size() - (bones.size() - i);
          for (size_t q = next; q <= end; ++q) {
            if (std::fabs(u[q] - v[i]) < std::fabs(u[best] - v[i])) best = q;
          }
          assign(best, i);
          next = best + 1;
        }
      }
    }
    top = k;
  }
}

// A collar joint without a bone takes the bone right above the upper arm when that bone lies
// strictly below the chest bone (a clavicle the preset did not name).
void fill_collar(const Rig& rig, BoneMap& map, std::vector<char>& used, int collar, int shoulder) {
  if (map[collar] >= 0 || map[shoulder] < 0) return;
  int chest = -1;
  for (int j = kJointParents[collar]; j >= 0; j = kJointParents[j]) {
    if (map[j] >= 0) {
      chest = map[j];
      break;
    }
  }
  if (chest < 0) return;
  const std::vector<int> path = path_between(rig, chest, map[shoulder]);
  if (!path.empty() && !used[path.back()]) {
    map[collar] = path.back();
    used[path.back()] = 1;
  }
}

}  // namespace

BoneMap resolve_map(const Rig& rig_in, const BoneMap& in) {
  const Rig rig = conditioned_rig(rig_in);
  BoneMap map = in;
  std::vector<char> used(rig.bones.size(), 0);
  for (int j = 0; j < kJoints; ++j) {
    const int b = map[j];
    if (b < -1 || b >= static_cast<int>(rig.bones.size())) {
      throw Error(std::string("joint ") + kJointLabels[j] + " maps to bone index " +
                  std::to_string(b) + ", outside the armature's " +
                  std::to_string(rig.bones.size()) + " bones");
    }
    if (b < 0) continue;
    if (used[b]) {
      throw Error("bone \"" + rig.bones[b].name + "\" is mapped to two joints (one is " +
                  kJointLabels[j] + ")");
    }
    used[b] = 1;
  }
  std::string missing;
  for (int j : kRequired) {
    if (map[j] < 0) missing += std::string(missing.empty() ? "" : ", ") + kJointLabels[j];
  }
  if (map[kNeck] < 0 && map[kHead] < 0)
    missing += std::string(missing.empty() ? "" : ", ") + "neck or head";
  if (!missing.empty()) throw Error("no bone is mapped to the required joints: " + missing);
  fill_spine(rig, map, used);
  fill_collar(rig, map, used, kLCollar, kLShoulder);
  fill_collar(rig, map, used, kRCollar, kRShoulder);
  return map;
}

Prepared prepare(const Rig& rig, const BoneMap& in) {
  Prepared p;
  p.map = resolve_map(rig, in);
  const int nb = static_cast<int>(rig.bones.size());
  p.bone_joint.assign(nb, -1);
  for (int j = 0; j < kJoints; ++j) {
    if (p.map[j] >= 0) {
      p.bone_joint[p.map[j]] = j;
      p.usable[j] = true;
      p.rest[j] = head(rig, p.map[j]);
    }
  }
  // Leaves without a bone of their own (toe, head) sit at the tail of their parent's bone, so the
  // ankle and neck still have a segment to follow.
  for (int j : {kLFoot, kRFoot, kHead}) {
    const int parent_bone = p.map[kJointParents[j]];
    if (!p.usable[j] && parent_bone >= 0) {
      p.usable[j] = true;
      p.rest[j] = rig.bones[parent_bone].tail;
    }
  }
  for (int j = 0; j < kJoints; ++j) {
    p.parent[j] = -1;
    p.primary[j] = -1;
    if (!p.usable[j]) continue;
    for (int a = kJointParents[j]; a >= 0; a = kJointParents[a]) {
      if (p.usable[a]) {
        p.parent[j] = a;
        break;
      }
    }
    if (p.parent[j] >= 0) p.children[p.parent[j]].push_back(j);
  }
  // The primary child continues the body's main chain (spine towards the head); elsewhere the
  // only child. Its segment is matched exactly; the other children only set the twist.
  for (int j = 0; j < kJoints; ++j) {
    for (int c : p.children[j]) {
      const bool axial = c == kSpine1 || c == kSpine2 || c == kSpine3 || c == kNeck || c == kHead;
      if (p.primary[j] < 0 || axial) p.primary[j] = c;
      if (axial) break;
    }
    // A side child that starts where this joint starts (cgspeed's CMU collars on "Spine1") has
    // no segment to set the twist with: it is left out of the twist; the main chain's must exist.
    std::vector<int> kept;
    for (int c : p.children[j]) {
      if ((p.rest[c] - p.rest[j]).norm() >= 1e-9) {
        kept.push_back(c);
      } else if (c == p.primary[j]) {
        throw Error(std::string("the bones mapped to ") + kJointLabels[j] + " and " +
                    kJointLabels[c] + " start at the same point, so that segment has no direction");
      }
    }
    p.children[j] = kept;
  }
  p.placed.assign(nb, 0);
  p.animated.assign(nb, 0);
  for (int b = 0; b < nb; ++b) {
    const int j = p.bone_joint[b];
    if (j < 0) continue;
    p.animated[b] = 1;
    const int mp = j == kPelvis ? -1 : p.parent[j];
    const int parent_bone = mp >= 0 ? p.map[mp] : -1;
    // Walk up: reaching the mapped parent's bone before any other mapped bone means the rig's
    // hierarchy carries this bone; otherwise it is placed in armature space.
    bool carried = parent_bone < 0 && j != kPelvis;
    for (int a = rig.bones[b].parent; a >= 0; a = rig.bones[a].parent) {
      if (a == parent_bone) {
        carried = true;
        break;
      }
      p.animated[a] = 1;
      if (p.bone_joint[a] >= 0) break;
    }
    p.placed[b] = j == kPelvis || !carried;
    if (p.placed[b] && j != kPelvis && rig.bones[b].connected) {
      throw Error("bone \"" + rig.bones[b].name + "\" is connected to a parent that is not the " +
                  "bone of " + kJointLabels[mp] + ", so it cannot be placed (disconnect it)");
    }
  }
  return p;
}

}  // namespace motionclr::retarget
