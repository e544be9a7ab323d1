// pybind11 bindings of the retargeter (motionclr/retarget.h). The rig arrives as plain arrays
// (what addon/retarget_apply.read_rig collects from Blender), so this module never sees bpy.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <chrono>
#include <string>

#include "motionclr/retarget.h"

namespace py = pybind11;
using namespace motionclr;

namespace {

using F64 = py::array_t<double, py::array::c_style | py::array::forcecast>;

retarget::Rig rig_from_python(const py::dict& d) {
  for (const char* key : {"names", "parents", "rest"}) {
    if (!d.contains(key)) throw Error(std::string("the rig dict needs \"") + key + "\"");
  }
  const auto names = d["names"].cast<std::vector<std::string>>();
  const auto parents = d["parents"].cast<std::vector<int>>();
  const F64 rest = d["rest"].cast<F64>();
  const size_t n = names.size();
  if (parents.size() != n) throw Error("rig: names and parents differ in length");
  if (rest.ndim() != 3 || rest.shape(0) != static_cast<py::ssize_t>(n) || rest.shape(1) != 4 ||
      rest.shape(2) != 4) {
    throw Error("rig: rest must have shape [bones, 4, 4]");
  }
  F64 tails;
  if (d.contains("tails")) {
    tails = d["tails"].cast<F64>();
    if (tails.ndim() != 2 || tails.shape(0) != static_cast<py::ssize_t>(n) || tails.shape(1) != 3)
      throw Error("rig: tails must have shape [bones, 3]");
  }
  std::vector<bool> connected(n, false);
  if (d.contains("connected")) connected = d["connected"].cast<std::vector<bool>>();
  if (connected.size() != n) throw Error("rig: connected must have one entry per bone");
  std::vector<bool> inherit(n, true);
  if (d.contains("inherit_rotation")) inherit = d["inherit_rotation"].cast<std::vector<bool>>();
  if (inherit.size() != n) throw Error("rig: inherit_rotation must have one entry per bone");
  retarget::Rig rig;
  rig.bones.resize(n);
  for (size_t b = 0; b < n; ++b) {
    retarget::RigBone& bone = rig.bones[b];
    bone.name = names[b];
    bone.parent = parents[b];
    // Row-major [4, 4] as mathutils writes it.
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) bone.rest(r, c) = rest.at(b, r, c);
    bone.tail = tails.size()
                    ? Eigen::Vector3d(tails.at(b, 0), tails.at(b, 1), tails.at(b, 2))
                    : Eigen::Vector3d(bone.rest.block<3, 1>(0, 3) + bone.rest.block<3, 1>(0, 1));
    bone.connected = connected[b];
    bone.inherit_rotation = inherit[b];
  }
  if (d.contains("object_matrix")) {
    const F64 m = d["object_matrix"].cast<F64>();
    if (m.ndim() != 2 || m.shape(0) != 4 || m.shape(1) != 4)
      throw Error("rig: object_matrix must have shape [4, 4]");
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) rig.object_matrix(r, c) = m.at(r, c);
  }
  return rig;
}

int joint_index(const std::string& name) {
  for (int j = 0; j < retarget::kJoints; ++j) {
    if (name == retarget::joint_name(j)) return j;
  }
  throw Error("unknown joint \"" + name + "\" in the bone map (see motionclr.JOINT_NAMES)");
}

// {joint name: bone name or index} -> joint -> bone index.
retarget::BoneMap map_from_python(const py::dict& m, const retarget::Rig& rig) {
  retarget::BoneMap map;
  map.fill(-1);
  for (const auto& kv : m) {
    const int j = joint_index(kv.first.cast<std::string>());
    if (kv.second.is_none()) continue;
    if (py::isinstance<py::str>(kv.second)) {
      const auto bone = kv.second.cast<std::string>();
      int found = -1;
      for (size_t b = 0; b < rig.bones.size(); ++b) {
        if (rig.bones[b].name == bone) found = static_cast<int>(b);
      }
      if (found < 0) throw Error("the bone map names \"" + bone + "\", which the armature lacks");
      map[j] = found;
    } else {
      map[j] = kv.second.cast<int>();
    }
  }
  return map;
}

template <typename T>
py::array_t<T> array(const std::vector<T>& v, const std::vector<py::ssize_t>& shape) {
  py::array_t<T> a(shape);
  std::copy(v.begin(), v.end(), a.mutable_data());
  return a;
}

py::array_t<bool> bools(const std::vector<char>& v, const std::vector<py::ssize_t>& shape) {
  py::array_t<bool> a(shape);
  for (size_t i = 0; i < v.size(); ++i) a.mutable_data()[i] = v[i] != 0;
  return a;
}

py::dict run(const py::array_t<float, py::array::c_style | py::array::forcecast>& joints,
             const py::dict& rig_dict, const py::dict& bone_map, double fps,
             const std::string& root_mode, const std::string& root_target,
             bool scale_root_by_hip_height, bool align_facing, bool foot_lock,
             double contact_height, double contact_speed, int blend_frames,
             const std::string& start, double lock_creep, bool lock_lift,
             double lock_max_leg_change) {
  if (!(joints.ndim() == 3 && joints.shape(1) == 22 && joints.shape(2) == 3)) {
    throw Error("joints must have shape [T, 22, 3]");
  }
  const retarget::Rig rig = rig_from_python(rig_dict);
  const retarget::BoneMap map = map_from_python(bone_map, rig);
  retarget::Options o;
  o.fps = fps;
  if (root_mode == "full") {
    o.root_mode = retarget::RootMode::Full;
  } else if (root_mode == "in_place") {
    o.root_mode = retarget::RootMode::InPlace;
  } else if (root_mode == "vertical") {
    o.root_mode = retarget::RootMode::Vertical;
  } else {
    throw Error("root_mode must be \"full\", \"in_place\" or \"vertical\", got \"" + root_mode +
                "\"");
  }
  if (root_target == "bone" || root_target == "hips") {
    o.root_target = retarget::RootTarget::Bone;
  } else if (root_target == "object") {
    o.root_target = retarget::RootTarget::Object;
  } else {
    throw Error("root_target must be \"hips\" or \"object\", got \"" + root_target + "\"");
  }
  o.scale_root_by_hip_height = scale_root_by_hip_height;
  o.align_facing = align_facing;
  o.foot_lock = foot_lock;
  o.contact_height = contact_height;
  o.contact_speed = contact_speed;
  o.blend_frames = blend_frames;
  o.lock_creep = lock_creep;
  o.lock_lift = lock_lift;
  if (!(lock_max_leg_change >= 0.0)) throw Error("lock_max_leg_change must be >= 0 degrees");
  o.lock_max_leg_change = lock_max_leg_change;
  if (start == "rig") {
    o.start = retarget::Start::Rig;
  } else if (start == "world") {
    o.start = retarget::Start::World;
  } else if (start == "convention") {
    o.start = retarget::Start::Convention;
  } else {
    throw Error("start must be \"rig\", \"world\" or \"convention\", got \"" + start + "\"");
  }
  const Mat src = Eigen::Map<const Mat>(joints.data(), joints.shape(0), 66);
  retarget::Result r;
  double seconds = 0;
  {
    py::gil_scoped_release nogil;
    const auto t0 = std::chrono::steady_clock::now();
    r = retarget::retarget(src, rig, map, o);
    seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  const py::ssize_t T = r.frames, B = r.bones;
  py::dict out;
  out["rotations"] = array(r.rotations, {T, B, 4});
  out["locations"] = array(r.locations, {T, B, 3});
  out["animated"] = bools(r.animated, {B});
  out["located"] = bools(r.located, {B});
  out["object_offset"] = array(r.object_offset, {T, 3});
  py::dict resolved;
  for (int j = 0; j < retarget::kJoints; ++j) {
    if (r.bone_map[j] >= 0) resolved[retarget::joint_name(j)] = rig.bones[r.bone_map[j]].name;
  }
  out["bone_map"] = resolved;
  out["root_bone"] = rig.bones[r.root_bone].name;
  out["hip_scale"] = r.hip_scale;
  out["facing_yaw"] = r.facing_yaw;
  out["source_start_yaw"] = r.source_start_yaw;
  out["leg_change_mean_deg"] = r.leg_change_mean_deg;
  out["leg_change_max_deg"] = r.leg_change_max_deg;
  out["lock_frames_limited"] = r.lock_frames_limited;
  out["source_floor"] = r.source_floor;
  out["target_floor"] = r.target_floor;
  out["foot_skate_source"] = r.foot_skate_source;
  out["foot_skate_before"] = r.foot_skate_before;
  out["foot_skate_after"] = r.foot_skate_after;
  out["foot_lock_applied"] = r.foot_lock_applied;
  out["rest_deviation"] = r.rest_deviation;
  out["contacts"] = bools(r.contacts, {T, 2});
  out["joints_world"] = array(r.joints_world, {T, 22, 3});
  out["source_world"] = array(r.source_world, {T, 22, 3});
  out["seconds"] = seconds;
  return out;
}

}  // namespace

void bind_retarget(py::module_& m) {
  m.def("retarget", &run, py::arg("joints"), py::arg("rig"), py::arg("bone_map"),
        py::arg("fps") = 20.0, py::arg("root_mode") = "full", py::arg("root_target") = "hips",
        py::arg("scale_root_by_hip_height") = true, py::arg("align_facing") = true,
        py::arg("foot_lock") = true, py::arg("contact_height") = 0.05,
        py::arg("contact_speed") = 0.045, py::arg("blend_frames") = 4, py::arg("start") = "rig",
        py::arg("lock_creep") = 0.0, py::arg("lock_lift") = true,
        py::arg("lock_max_leg_change") = 0.0,
        "Joint positions [T, 22, 3] (HumanML3D) -> per-bone local rotations and root motion for "
        "an armature given as {names, parents, rest [B,4,4] (Bone.matrix_local), tails [B,3], "
        "connected, inherit_rotation, object_matrix [4,4]} and a bone map {joint name: bone name}. "
        "Returns a dict "
        "(rotations [T,B,4] wxyz, locations [T,B,3], animated/located [B], object_offset [T,3], "
        "the resolved bone_map, hip_scale, facing_yaw, source_start_yaw, foot_skate_source/before/"
        "after, leg_change_mean_deg/max_deg (how far locking turned the legs), rest_deviation (the "
        "largest rest-rotation noise corrected), contacts, "
        "joints_world, source_world, seconds).");
  m.def(
      "resolve_bone_map",
      [](const py::dict& rig_dict, const py::dict& bone_map) {
        const retarget::Rig rig = rig_from_python(rig_dict);
        const retarget::BoneMap map = retarget::resolve_map(rig, map_from_python(bone_map, rig));
        py::dict out;
        for (int j = 0; j < retarget::kJoints; ++j) {
          if (map[j] >= 0) out[retarget::joint_name(j)] = rig.bones[map[j]].name;
        }
        return out;
      },
      py::arg("rig"), py::arg("bone_map"),
      "The bone map with spine and collar chains filled by arc length (raises Error naming "
      "missing required joints).");
}
