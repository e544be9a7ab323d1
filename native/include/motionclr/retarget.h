// Retargeting: the engine's 22 joint positions -> per-bone local rotations and root motion for any
// humanoid armature, relative to that armature's OWN rest pose (so T-pose, A-pose, arms-down rigs
// and any bone roll work without re-posing).
//
//   motionclr::retarget::Rig rig;            // rest matrices (Blender's Bone.matrix_local)
//   rig.bones.push_back({"Hips", -1, rest});  // ... parents before children
//   rig.object_matrix = matrix_world;
//   std::array<int, 22> map = ...;           // joint -> bone index, -1 = unmapped
//   auto res = motionclr::retarget::retarget(joints, rig, map, {});
//   // res.rotations[(t * bones + b) * 4 ..]: local quaternion (w, x, y, z) = pose_bone rotation
//
// Method (docs/retargeting.md): every mapped bone gets an armature-space rotation G (rest -> pose)
// whose primary axis maps the rig's rest segment (bone head -> head of the bone of its mapped child
// joint) exactly onto the observed source segment. Twist comes from a second observed vector (hip
// line, shoulder line, limb plane); joints with several mapped children (pelvis, chest) use an
// SVD/Kabsch fit with a reflection fix, then an exact swing on the primary child. Local rotations
// are Rrest^T * Gparent^T * G * Rrest. Bones whose parent is not the bone of their mapped parent
// joint (IK controls parented to a root bone) are placed in armature space (rotation + location).
// Foot locking runs on the TARGET: FK, contacts from the source, pins, two-bone IK.
#pragma once
#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "motionclr/engine.h"
#include "motionclr/error.h"

namespace motionclr::retarget {

constexpr int kJoints = 22;

// One bone of the target armature, in armature space (Blender's Bone.matrix_local: rigid, the
// bone's Y axis along head->tail; translation = head).
struct RigBone {
  std::string name;
  int parent = -1;  // index into Rig::bones, smaller than this bone's index
  Eigen::Matrix4d rest = Eigen::Matrix4d::Identity();
  Eigen::Vector3d tail = Eigen::Vector3d::Zero();  // armature space
  bool connected = false;                          // Bone.use_connect: location cannot be keyed
  // Bone.use_inherit_rotation: when false the bone's rotation (and location axes) are relative
  // to its rest orientation in armature space, not to the parent's pose.
  bool inherit_rotation = true;
};

struct Rig {
  std::vector<RigBone> bones;
  // The armature object's matrix_world (any location, rotation and scale, e.g. FBX's 0.01 scale
  // with a 90 degree X rotation). Source motion is placed in WORLD space and converted back.
  Eigen::Matrix4d object_matrix = Eigen::Matrix4d::Identity();
};

// Joint index -> bone index (-1: unmapped). Required: pelvis, hips, knees, ankles, shoulders,
// elbows, wrists; everything else is optional (spine joints missing from the map are filled from
// the bones between the pelvis and neck bones by arc length; collars likewise).
using BoneMap = std::array<int, kJoints>;

enum class RootMode { Full, InPlace, Vertical };
enum class RootTarget { Bone, Object };
// Where the take starts. Convention: the clip's +Z (the HumanML3D frame-0 convention) is turned to
// the rig's facing, the start pelvis put on the rig's. Rig: the body's own facing at frame 0
// (hip and shoulder lines; generated clips start up to ~20 degrees off +Z) is turned to the
// rig's facing, so a walk forward goes where the rig looks. World: the clip's own coordinates
// (its origin on the world origin, +Z along world -Y), no turn.
enum class Start { Convention, Rig, World };

struct Options {
  double fps = 20.0;
  RootMode root_mode = RootMode::Full;
  RootTarget root_target = RootTarget::Bone;
  bool scale_root_by_hip_height = true;
  bool align_facing = true;  // turn the motion to the rig's rest facing direction (about world Z)
  Start start = Start::Convention;
  // Applied in RootMode::Full only (in place, feet must slide). Locking scales the root path to
  // the rig's leg length even when scale_root_by_hip_height is off: a stride that does not fit
  // the legs could only be pinned by bending them.
  bool foot_lock = true;
  double contact_height = 0.05;  // source metres above the floor
  double contact_speed = 0.045;  // source metres per frame at 20 fps (horizontal)
  int blend_frames = 4;          // smoothstep entry/exit of each pinned contact
  double lock_creep = 0.0;       // a pinned foot may creep this far, source metres/frame at 20 fps
  // Lift a swinging foot that passes lower over the floor than the source's to its clearance.
  bool lock_lift = true;
  // The most locking may turn a thigh or shin from the generated leg in one frame (degrees; 0:
  // no limit). Where pinning the foot fully would turn it further (a nearly straight leg at a
  // contact's entry or exit), the foot goes only as far toward its pin as the limit allows.
  double lock_max_leg_change = 0.0;
  double skate_height = 0.05;  // GMD foot-skate metric, source metres
  double skate_speed = 0.025;  // source metres per frame at 20 fps
};

struct Result {
  int frames = 0, bones = 0;
  std::vector<double> rotations;  // [frames, bones, 4] local quaternion w, x, y, z
  std::vector<double> locations;  // [frames, bones, 3] pose_bone.location (root / placed bones)
  std::vector<char> animated;     // [bones] 1 if the bone's rotation should be keyed
  std::vector<char> located;      // [bones] 1 if the bone's location should be keyed
  // [frames, 3] world-space translation of the root relative to its rest place (root_target
  // Object: the caller turns it into object location keys; zero rows otherwise).
  std::vector<double> object_offset;
  BoneMap bone_map{};             // resolved map (with filled chains)
  int root_bone = -1;             // the bone mapped to the pelvis
  double hip_scale = 1.0;         // world units per source metre
  double facing_yaw = 0.0;        // radians about world Z applied to the source
  double source_start_yaw = 0.0;  // the source body's facing at frame 0, radians from +Z (about Y)
  double source_floor = 0.0;      // metres (HumanML3D Y)
  double target_floor = 0.0;      // world Z
  double foot_skate_source = 0, foot_skate_before = 0, foot_skate_after = 0;
  // The largest rest-matrix deviation from a rotation (max |R^T R - I| entry) that was corrected
  // as importer noise; rests further off than 5e-3 are refused with an Error naming the bone.
  double rest_deviation = 0;
  bool foot_lock_applied = false;
  // How far locking turned the thigh and shin directions from the generated legs (degrees):
  // mean over all leg bones and frames, and the largest.
  double leg_change_mean_deg = 0, leg_change_max_deg = 0;
  int lock_frames_limited = 0;       // leg-frames whose pin Options::lock_max_leg_change cut short
  std::vector<char> contacts;        // [frames, 2] left, right
  std::vector<double> joints_world;  // [frames, 22, 3] target FK of the mapped joints (world)
  std::vector<double> source_world;  // [frames, 22, 3] the source placed in world (scaled)
};

// Validates the rig and the map (throws Error naming the problem), then solves every frame.
// Rest rotations off orthonormal by float noise (up to 5e-3) are orthonormalised first.
// joints: [frames, 66] (22 x xyz, HumanML3D: metres, Y up, facing +Z at frame 0).
Result retarget(const Mat& joints, const Rig& rig, const BoneMap& map, const Options& opt);

// The joint's name as motionclr.JOINT_NAMES spells it ("pelvis", "left_hip", ...).
const char* joint_name(int joint);

// The map after filling spine/collar chains by arc length (what retarget() uses); throws Error
// naming required joints that have no bone.
BoneMap resolve_map(const Rig& rig, const BoneMap& map);

// ---- the building blocks (public so they can be tested on their own) ----

// Shortest rotation taking direction a onto direction b (180 degrees about a perpendicular axis
// when they are opposite; identity for a zero vector).
Eigen::Matrix3d swing(const Eigen::Vector3d& a, const Eigen::Vector3d& b);
// The rotation taking the frame (a1, a2) onto (b1, b2): a1 maps exactly onto b1, and the
// component of a2 perpendicular to a1 onto that of b2 (its twist about the primary axis).
Eigen::Matrix3d frame_rotation(const Eigen::Vector3d& a1, const Eigen::Vector3d& a2,
                               const Eigen::Vector3d& b1, const Eigen::Vector3d& b2);
// Weighted orthogonal Procrustes (Kabsch): the proper rotation R minimising sum w |R a_i - b_i|^2
// over the (normalised) vectors; a reflection is fixed by flipping the weakest singular axis.
Eigen::Matrix3d procrustes(const std::vector<Eigen::Vector3d>& a,
                           const std::vector<Eigen::Vector3d>& b, const std::vector<double>& w);
// Analytic two-bone IK: the new middle joint for root r, middle m and end e reaching target t,
// lengths |m-r| and |e-m| kept exactly, bending in the plane of (r, t, m) (pole: the old middle).
Eigen::Vector3d two_bone_ik(const Eigen::Vector3d& r, const Eigen::Vector3d& m,
                            const Eigen::Vector3d& e, const Eigen::Vector3d& t);
// GMD foot-skate ratio: share of (foot, frame) pairs where the foot is below `height` above the
// floor (z = up axis value) and moves horizontally faster than `speed` per frame.
// feet: [frames, 2, 3] positions, `up` = 1 (Y up) or 2 (Z up).
double foot_skate_ratio(const std::vector<double>& feet, int frames, int up, double floor,
                        double height, double speed);

}  // namespace motionclr::retarget
