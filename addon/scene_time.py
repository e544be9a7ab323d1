"""Scene time: the one boundary between the engine's clip frames and the scene's frames.

The engine makes clips at 20 frames per second; a Blender scene runs at its own rate (24 by
default, also 23.976, 25, 29.97, 30, 50, 60, 120 or any fps / fps_base). Everything the artist
sees is scene time: a take is resampled to the scene's rate and keyed on whole scene frames, word
ranges are typed in scene frames, the scene's end follows the take, and range errors speak in
scene frames and seconds. Clip frames exist only between this module and the engine.

No bpy here: a scene is anything with .render.fps and .render.fps_base.
"""

import math

import numpy as np

from .native import constants

ENGINE_FPS = constants.FPS
_EPS = 1e-6  # frames: float slack when a scene time lands on a clip frame (23.976 fps and the like)


def scene_fps(scene):
    """Frames per second of the scene (fps / fps_base, so 24 / 1.001 = 23.976)."""
    fps = scene.render.fps / scene.render.fps_base
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"the scene's frame rate is not usable ({scene.render.fps} / {scene.render.fps_base})")
    return fps


def scene_frame_count(clip_frames, fps, engine_fps=ENGINE_FPS):
    """Whole scene frames a clip covers: from its first clip frame's time to its last one's."""
    if clip_frames < 1:
        raise ValueError("a clip needs at least one frame")
    last = (clip_frames - 1) / engine_fps  # seconds of the last clip frame
    return int(math.floor(last * fps + _EPS)) + 1


def resample(joints, fps, engine_fps=ENGINE_FPS):
    """[T, ...] clip-rate samples -> [K, ...] samples at whole scene frames (linear in time).

    Scene frame k shows time k / fps; it falls between two clip frames and gets the linear blend
    of their joint positions. Frames that coincide with a clip frame (every 3rd at 60 fps, every
    one at 20 fps) keep its exact values."""
    joints = np.asarray(joints)
    n = joints.shape[0]
    k = scene_frame_count(n, fps, engine_fps)
    if abs(fps - engine_fps) < 1e-9:
        return joints.copy()
    u = np.arange(k) * (engine_fps / fps)
    i0 = np.minimum(np.floor(u + _EPS).astype(np.int64), n - 1)
    w = np.clip(u - i0, 0.0, 1.0)
    w[w < _EPS] = 0.0
    i1 = np.minimum(i0 + 1, n - 1)
    shape = (k,) + (1,) * (joints.ndim - 1)
    out = joints[i0] * (1.0 - w).reshape(shape) + joints[i1] * w.reshape(shape)
    return out.astype(joints.dtype, copy=False)


def clip_window(first, last, take_start, clip_frames, fps, what="range", engine_fps=ENGINE_FPS):
    """Inclusive scene frames [first, last] of a take starting at take_start -> clip frames [begin, end).

    Scene frame f covers the time [(f - take_start) / fps, (f - take_start + 1) / fps); the window is
    that time span in clip frames, clipped to the take and never empty when it overlaps the take.
    Raises ValueError in scene frames and seconds (never clip frames) when it does not."""
    scene_frames = scene_frame_count(clip_frames, fps, engine_fps)
    take_end = take_start + scene_frames - 1
    span = f"the take covers frames {take_start}-{take_end} ({clip_frames / engine_fps:.2f} s at {fps:g} fps)"
    if last < first:
        raise ValueError(f"{what}: frame {first} is after frame {last}; {span}")
    t0 = (first - take_start) / fps
    t1 = (last - take_start + 1) / fps
    begin = int(round(t0 * engine_fps))
    end = int(round(t1 * engine_fps))
    begin, end = max(0, begin), min(clip_frames, end)
    if end <= begin:
        if t1 <= 0 or t0 * engine_fps >= clip_frames - _EPS:
            raise ValueError(
                f"{what}: frames {first}-{last} ({t0:.2f}-{t1:.2f} s into the take) lie outside it; {span}"
            )
        # A sliver of the take (one frame at a high rate): at least the clip frame it falls in.
        begin = max(0, min(int(math.floor(t0 * engine_fps)), clip_frames - 1))
        end = begin + 1
    return begin, end


def scene_range(begin, end, take_start, fps, engine_fps=ENGINE_FPS):
    """Clip frames [begin, end) of a take starting at take_start -> inclusive scene frames (first,
    last): the inverse of clip_window, for showing the engine's windows on the timeline."""
    if end <= begin:
        raise ValueError(f"empty clip window [{begin}, {end})")
    first = take_start + int(round(begin * fps / engine_fps))
    last = take_start + int(round(end * fps / engine_fps)) - 1
    return first, max(first, last)
