"""Kinematic facts about a motion that its captions may state: speed, steps, stops, sides.

Captions are only as good as what they claim. The Bandai-Namco labels say "walk" or "kick" but not
how fast, how many steps, whether the figure stops at the end, or which foot kicks; people say all
of these ("takes four steps and stops", "kicks with the left foot"). This module measures them on
the joints, so a caption states a fact of its own clip (and of its mirror, where the sides swap
because the joints are mirrored before they are measured).

Joints are [T, 22, 3] in metres, Y up, at 20 fps, in the canonical frame of the features (the body
faces +Z at frame 0; the character's left is +X). The same measures serve the probe
(training/eval/probe.py), which checks generated motion with them.
"""

from __future__ import annotations

import numpy as np

FPS = 20
PELVIS, L_ANKLE, R_ANKLE, L_FOOT, R_FOOT, NECK, HEAD = 0, 7, 8, 10, 11, 12, 15
L_SHOULDER, R_SHOULDER, L_WRIST, R_WRIST = 16, 17, 20, 21
L_HIP, R_HIP = 1, 2


def root_speed(joints: np.ndarray) -> np.ndarray:
    """Horizontal pelvis speed per frame step (m/s), [T-1]."""
    d = np.diff(joints[:, PELVIS, [0, 2]], axis=0)
    return np.linalg.norm(d, axis=-1) * FPS


def facing(joints: np.ndarray) -> np.ndarray:
    """Unit horizontal forward vector per frame, [T, 2] as (x, z)."""
    across = (joints[:, L_HIP] - joints[:, R_HIP]) + (joints[:, L_SHOULDER] - joints[:, R_SHOULDER])
    fwd = np.stack([-across[:, 2], across[:, 0]], axis=-1)  # up x across, with left = +X, forward = +Z
    return fwd / np.maximum(np.linalg.norm(fwd, axis=-1, keepdims=True), 1e-9)


def yaw_change(joints: np.ndarray) -> float:
    """Signed heading change from the first to the last frame in degrees (positive = to the left)."""
    f = facing(joints)
    ang = np.unwrap(np.arctan2(f[:, 0], f[:, 1]))
    return float(np.degrees(ang[-1] - ang[0]))


def displacement_along_facing(joints: np.ndarray) -> tuple[float, float]:
    """Root travel (forward, leftward) in metres, measured in the body frame of the first frame."""
    f0 = facing(joints[:1])[0]
    left0 = np.array([f0[1], -f0[0]])  # forward rotated by +90 degrees about Y (towards +X at rest)
    d = joints[-1, PELVIS, [0, 2]] - joints[0, PELVIS, [0, 2]]
    return float(d @ f0), float(d @ left0)


def foot_strikes(joints: np.ndarray, floor: float | None = None) -> int:
    """Number of footfalls: a foot coming to rest near the floor after being in the air."""
    floor = float(joints[..., 1].min()) if floor is None else floor
    count = 0
    for ankle, toe in ((L_ANKLE, L_FOOT), (R_ANKLE, R_FOOT)):
        speed = np.linalg.norm(np.diff(joints[:, [ankle, toe]], axis=0), axis=-1).max(-1) * FPS
        low = joints[1:, toe, 1] - floor < 0.06
        planted = (speed < 0.35) & low
        # A footfall is a planted run of >= 2 frames following >= 3 frames of a moving foot.
        moving = 0
        run = 0
        for p in planted:
            if p:
                run += 1
                if run == 2 and moving >= 3:
                    count += 1
                if run >= 2:
                    moving = 0
            else:
                run = 0
                moving += 1
    return count


def stops_at_end(joints: np.ndarray) -> bool:
    """True when the figure travels and then stands for the last 0.75 s."""
    speed = root_speed(joints)
    tail = int(0.75 * FPS)
    if len(speed) < 3 * tail:
        return False
    return bool(speed[-tail:].mean() < 0.15 and speed[: -tail].mean() > 0.5)


def wrist_height_over_head(joints: np.ndarray) -> np.ndarray:
    """Per frame, (left, right) wrist height above the head joint in metres, [T, 2]."""
    return np.stack([joints[:, L_WRIST, 1], joints[:, R_WRIST, 1]], axis=-1) - joints[:, HEAD, 1:2]


def foot_lift(joints: np.ndarray) -> tuple[float, float]:
    """Highest (left, right) ankle height above that ankle's lowest point in the clip, metres."""
    return tuple(float(joints[:, j, 1].max() - joints[:, j, 1].min()) for j in (L_ANKLE, R_ANKLE))


def punch_reach(joints: np.ndarray) -> tuple[float, float]:
    """Largest (left, right) wrist distance ahead of the neck along the body's facing, metres."""
    f = facing(joints)
    out = []
    for w in (L_WRIST, R_WRIST):
        rel = joints[:, w, [0, 2]] - joints[:, NECK, [0, 2]]
        out.append(float((rel * f).sum(-1).max()))
    return tuple(out)


def head_drop(joints: np.ndarray) -> float:
    """Largest drop of the head relative to the pelvis from its first-frame height, metres."""
    rel = joints[:, HEAD, 1] - joints[:, PELVIS, 1]
    return float(rel[0] - rel.min())


def lateral_reversals(joints: np.ndarray, wrist: int, min_swing: float = 0.04, axis: str = "lateral") -> int:
    """Direction changes of a wrist's motion relative to the neck along one body axis ("lateral":
    side to side, the usual wave; "vertical" or "forward" for waves that pump or flap), counting
    swings of >= min_swing metres."""
    f = facing(joints)
    rel = joints[:, wrist] - joints[:, NECK]
    if axis == "vertical":
        x = rel[:, 1]
    else:
        direction = np.stack([f[:, 1], -f[:, 0]], axis=-1) if axis == "lateral" else f
        x = (rel[:, [0, 2]] * direction).sum(-1)
    # Hysteresis: count a reversal when the wrist has travelled min_swing back from its extreme.
    count, direction, extreme = 0, 0, x[0]
    for v in x[1:]:
        if direction >= 0 and v > extreme:
            extreme = v
            direction = 1 if v - x[0] > 0 else direction
        elif direction <= 0 and v < extreme:
            extreme = v
        if direction >= 0 and extreme - v > min_swing:
            count += direction == 1
            direction, extreme = -1, v
        elif direction <= 0 and v - extreme > min_swing:
            count += direction == -1
            direction, extreme = 1, v
    return count


def describe(joints: np.ndarray, content: str) -> dict:
    """Facts a caption may state about this clip; keys are absent when they do not apply."""
    facts: dict = {}
    speed = root_speed(joints)
    facts["speed"] = float(speed.mean())
    locomotion = content.startswith(("walk", "run", "dash"))
    if locomotion:
        facts["steps"] = foot_strikes(joints)
        facts["stops"] = stops_at_end(joints)
    if content == "kick":
        lift_l, lift_r = foot_lift(joints)
        facts["side"] = "left" if lift_l > lift_r else "right"
    if content == "punch":
        reach_l, reach_r = punch_reach(joints)
        facts["side"] = "left" if reach_l > reach_r else "right"
    if content.startswith("raise-up"):
        over = wrist_height_over_head(joints)
        hand = {"both": over.min(-1), "left": over[:, 0], "right": over[:, 1]}[content.split("-")[2]]
        # Raised and brought back down: the hand(s) end well below where they peaked.
        facts["lowers"] = bool(hand.max() - hand[-5:].mean() > 0.3)
    return facts
