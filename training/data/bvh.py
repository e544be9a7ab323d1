"""BVH reader with full forward kinematics (per-joint translation channels included).

The Bandai-Namco files give every joint 6 channels (Xpos Ypos Zpos Zrot Xrot Yrot); their rest
offsets lie along local X, so only full FK with the translation channels yields the real pose.

The reader also takes user files (training.import_mocap), so it is defensive: size, joint, depth and
frame caps, and every error names the file and line (BvhError).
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


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and, where known, the line."""

    def __init__(self, path, line, problem):
        self.path, self.line, self.problem = str(path), line, problem
        where = f"{path}:{line}" if line else str(path)
        super().__init__(f"{where}: {problem}")


# Caps that keep a hostile or broken file from exhausting memory or recursion (a real skeleton has
# a few hundred joints at most; 200,000 frames is 55 minutes at 60 fps).
MAX_BYTES = 1 << 30
MAX_JOINTS = 1024
MAX_DEPTH = 64
MAX_FRAMES = 200_000
CHANNEL_NAMES = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


def _tokens(lines):
    """(token, line number) for every whitespace-separated token of the given (number, text) lines."""
    for number, text in lines:
        for tok in text.split():
            yield tok, number


def parse_bvh(path: pathlib.Path | str) -> BvhMotion:
    path = pathlib.Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise BvhError(path, 0, f"file of {size} bytes exceeds the {MAX_BYTES}-byte limit")
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise BvhError(path, 0, f"cannot read: {exc.strerror or exc}") from exc
    lines = text.splitlines()
    motion_line = next((i for i, ln in enumerate(lines) if ln.strip() == "MOTION"), None)
    if motion_line is None:
        raise BvhError(path, len(lines), "no MOTION section (truncated or not a BVH file)")
    toks = list(_tokens((i + 1, ln) for i, ln in enumerate(lines[:motion_line])))
    if not toks or toks[0][0] != "HIERARCHY":
        raise BvhError(path, toks[0][1] if toks else 1, "expected HIERARCHY at the start")
    names, parents, offsets, channels = [], [], [], []
    stack = []
    i = 1
    pending_end = False

    def need(k, what):
        if i + k >= len(toks):
            raise BvhError(path, toks[-1][1], f"hierarchy ends inside {what}")

    def number(k):
        tok, line = toks[i + k]
        try:
            v = float(tok)
        except ValueError:
            raise BvhError(path, line, f"expected a number, found {tok!r}") from None
        if not np.isfinite(v):
            raise BvhError(path, line, f"non-finite value {tok!r}")
        return v

    while i < len(toks):
        tok, line = toks[i]
        if tok in ("ROOT", "JOINT"):
            need(1, tok)
            if tok == "ROOT" and stack:
                raise BvhError(path, line, "ROOT inside another joint")
            if tok == "ROOT" and names:
                raise BvhError(path, line, "a second ROOT (only one skeleton per file is supported)")
            if tok == "JOINT" and not stack:
                raise BvhError(path, line, "JOINT outside the ROOT")
            if len(names) >= MAX_JOINTS:
                raise BvhError(path, line, f"more than {MAX_JOINTS} joints")
            names.append(toks[i + 1][0])
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            i += 2
        elif tok == "End":
            pending_end = True
            i += 2
        elif tok == "{":
            if len(stack) >= MAX_DEPTH:
                raise BvhError(path, line, f"hierarchy deeper than {MAX_DEPTH} levels")
            stack.append(-2 if pending_end else len(names) - 1)
            i += 1
        elif tok == "}":
            if not stack:
                raise BvhError(path, line, "unbalanced '}'")
            if stack.pop() == -2:
                pending_end = False
            i += 1
        elif tok == "OFFSET":
            need(3, "OFFSET")
            values = [number(k) for k in (1, 2, 3)]
            if not names:  # found by native/fuzz/fuzz_bvh.py: an OFFSET before any joint
                raise BvhError(path, line, "OFFSET before any ROOT or JOINT")
            if not pending_end:
                offsets[-1] = values
            i += 4
        elif tok == "CHANNELS":
            need(1, "CHANNELS")
            try:
                n = int(toks[i + 1][0])
            except ValueError:
                raise BvhError(path, line, f"bad channel count {toks[i + 1][0]!r}") from None
            if not 0 <= n <= 6 or not names:
                raise BvhError(path, line, f"bad CHANNELS {n}")
            need(1 + n, "CHANNELS")
            chans = [t for t, _ in toks[i + 2 : i + 2 + n]]
            bad = [c for c in chans if c not in CHANNEL_NAMES]
            if bad:
                raise BvhError(path, line, f"unknown channel {bad[0]!r}")
            channels[-1] = chans
            i += 2 + n
        else:
            i += 1
    if stack:
        raise BvhError(path, motion_line, "hierarchy not closed before MOTION")
    if not names:
        raise BvhError(path, motion_line, "no joints in the hierarchy")

    # MOTION header: "Frames: N" and "Frame Time: dt" on their own lines, then one line per frame.
    def header(k, label):
        no = motion_line + 1 + k
        if no >= len(lines) or not lines[no].strip().startswith(label):
            raise BvhError(path, no + 1, f"expected '{label} ...' after MOTION")
        return lines[no].split(":", 1)[1].strip(), no + 1

    n_text, n_line = header(0, "Frames:")
    try:
        n_frames = int(n_text)
    except ValueError:
        raise BvhError(path, n_line, f"bad frame count {n_text!r}") from None
    if not 0 < n_frames <= MAX_FRAMES:
        raise BvhError(path, n_line, f"frame count {n_frames} outside 1..{MAX_FRAMES}")
    dt_text, dt_line = header(1, "Frame Time:")
    try:
        frame_time = float(dt_text)
    except ValueError:
        raise BvhError(path, dt_line, f"bad frame time {dt_text!r}") from None
    if not (np.isfinite(frame_time) and 1e-4 <= frame_time <= 1.0):
        raise BvhError(path, dt_line, f"frame time {frame_time} outside 0.0001..1 s")
    width = sum(len(c) for c in channels)
    first = motion_line + 3
    rows = [ln for ln in lines[first:] if ln.strip()]
    try:
        values = np.array(" ".join(rows).split(), dtype=np.float64)
    except ValueError:
        values = None  # a non-number somewhere: found line by line below, for the message
    if values is None or values.size != n_frames * width or not np.isfinite(values).all():
        _locate_motion_error(path, lines, first, n_frames, width)
    return BvhMotion(names, parents, np.array(offsets), channels, frame_time, values.reshape(n_frames, width))


def _locate_motion_error(path, lines, first, n_frames, width):
    """Raises the BvhError for the first bad frame line (slow path, only for broken files)."""
    frame = 0
    for no in range(first, len(lines)):
        parts = lines[no].split()
        if not parts:
            continue
        if frame >= n_frames:
            raise BvhError(path, no + 1, f"more frame lines than the {n_frames} declared")
        if len(parts) != width:
            raise BvhError(path, no + 1, f"frame {frame} has {len(parts)} values, the hierarchy has {width} channels")
        for tok in parts:
            try:
                v = float(tok)
            except ValueError:
                raise BvhError(path, no + 1, f"frame {frame}: expected a number, found {tok!r}") from None
            if not np.isfinite(v):
                raise BvhError(path, no + 1, f"frame {frame}: non-finite value {tok!r}")
        frame += 1
    raise BvhError(path, len(lines), f"truncated: {frame} of {n_frames} declared frames")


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
