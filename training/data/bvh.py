"""Minimal BVH reader with full forward kinematics (per-joint translation channels included).

The Bandai-Namco files give every joint 6 channels (Xpos Ypos Zpos Zrot Xrot Yrot); their rest
offsets lie along local X, so only full FK with the translation channels yields the real pose.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np


@dataclasses.dataclass
class BvhMotion:
    names: list
    parents: list
    offsets: np.ndarray  # [J, 3]
    channels: list  # per joint: list of channel names
    frame_time: float
    frames: np.ndarray  # [T, total_channels]


def parse_bvh(path: pathlib.Path | str) -> BvhMotion:
    tokens = pathlib.Path(path).read_text().split()
    names, parents, offsets, channels = [], [], [], []
    stack = []
    i = 0
    pending_end = False
    while tokens[i] != "MOTION":
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            i += 2
        elif tok == "End":
            pending_end = True
            i += 2
        elif tok == "{":
            stack.append(-2 if pending_end else len(names) - 1)
            i += 1
        elif tok == "}":
            popped = stack.pop()
            if popped == -2:
                pending_end = False
            i += 1
        elif tok == "OFFSET":
            if not pending_end:
                offsets[-1] = [float(t) for t in tokens[i + 1 : i + 4]]
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            channels[-1] = tokens[i + 2 : i + 2 + n]
            i += 2 + n
        else:
            i += 1
    # parents recorded the stack top, which for End Sites never becomes a parent
    n_frames = int(tokens[i + 2])
    frame_time = float(tokens[i + 5])
    values = np.array(tokens[i + 6 :], dtype=np.float64)
    width = sum(len(c) for c in channels)
    if values.size != n_frames * width:
        raise ValueError(f"{path}: expected {n_frames}x{width} motion values, found {values.size}")
    return BvhMotion(names, parents, np.array(offsets), channels, frame_time, values.reshape(n_frames, width))


def _axis_rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., j, k] = -s
    m[..., k, j] = s
    return m


def world_positions(motion: BvhMotion) -> np.ndarray:
    """[T, J, 3] joint positions in the file's units."""
    t = len(motion.frames)
    n = len(motion.names)
    rot = np.zeros((t, n, 3, 3))
    pos = np.zeros((t, n, 3))
    col = 0
    for j in range(n):
        local_r = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()
        local_t = np.broadcast_to(motion.offsets[j], (t, 3)).copy()
        for ch in motion.channels[j]:
            v = motion.frames[:, col]
            col += 1
            if ch.endswith("position"):
                local_t[:, "XYZ".index(ch[0])] = v  # translation channels replace the offset
            else:
                local_r = local_r @ _axis_rotation(ch[0], v)  # applied in listed order
        p = motion.parents[j]
        if p < 0:
            rot[:, j] = local_r
            pos[:, j] = local_t
        else:
            rot[:, j] = rot[:, p] @ local_r
            pos[:, j] = np.einsum("tij,tj->ti", rot[:, p], local_t) + pos[:, p]
    return pos
