"""The generation pipeline shared by the panel's operators and the headless cli.py.

Every generation is one engine request (a dict: the Request's JSON form, motionclr/request.h). A
new take's request comes from the panel or the command line (new_request); an edit, a variation
or the attention view replays the request stored on a take (takes.take_request) with the keys
it changes. prepare() checks everything that can be checked before the engine runs (the length,
the rig's bones, the model, the request's keys and edit plan, resolved by engine.request), so a
bad request fails at once and changes nothing. Pending.finish() runs on the main thread after the
engine finished and writes the take(s), each with the request as run.
"""

import json
import time

import bpy
import numpy as np

from . import engine_host, native, prefs, reference_motion, scene_time, take_labels, takes
from .native import plans

# The prompt of a style row whose motion is a real clip (an action): the network still reads a text.
STYLE_MOTION_PROMPT = "a person moves."


class Pending:
    """A generation in flight: the engine job plus what to do with its rows."""

    def __init__(self, job, target_name, bone_map, preset, out_rows, meta, kind, source_take, settings_snapshot):
        self.job = job
        self.target_name = target_name
        self.bone_map = bone_map
        self.preset = preset
        self.out_rows = out_rows
        self.meta = meta
        self.kind = kind
        self.source_take = source_take
        self.settings_snapshot = settings_snapshot
        self.timings = {}
        self.style_action = ""  # name of the action a style edit read its motion from
        self.read_activity = False  # the run captured cross-attention for the takes' word activity
        self.label = ""  # an edit's short label ("waves x1.4"); generated takes and variations make theirs

    def coverage_warnings(self):
        """The engine's warning for each kept row whose prompt the model does not know or that is not
        English: the take is still made (the artist may want to try), but never silently."""
        coverage = (self.job.result or {}).get("coverage") or []
        return [coverage[r]["message"] for r in self.out_rows if r < len(coverage) and coverage[r]["warning"]]

    def finish(self, context):
        """Writes the takes; returns them ([] when the run was cancelled). Raises on engine errors."""
        job = self.job
        if job.cancelled:
            return []
        if job.error is not None:
            raise RuntimeError(job.error)
        scene = context.scene
        settings = scene.motionclr
        if self.target_name is None:  # the preview rig, built only now so a cancelled run leaves no trace
            arm = takes.preview_armature(context)
            self.bone_map, self.preset = takes.bone_map_for(None, arm)
        else:
            arm = bpy.data.objects.get(self.target_name)
            if arm is None or arm.type != "ARMATURE":
                raise RuntimeError(f"the target armature '{self.target_name}' was deleted during generation")
        joints = job.result["joints"]
        clip_frames = joints.shape[1]
        frame_start = scene.frame_start
        # The request as run, every default resolved: what the takes store and replay.
        meta = dict(self.meta, request=self.meta.get("request", job.result["request"]), seconds=job.seconds,
                    preset=self.preset, frame_start=frame_start)  # fmt: skip
        seed = meta["request"]["seed"]
        made = []
        self.timings = {"engine": job.seconds, "retarget": 0.0, "keyframe": 0.0, "assign": 0.0}
        for k, row in enumerate(self.out_rows):
            label = self._label(k)
            # The label leads the action's name, so a cut at Blender's 63 bytes only shortens the prompt.
            what = (
                f"{label} | {take_labels.short_prompt(meta['prompt'])}" if self.kind != "GENERATE" else meta["prompt"]
            )
            name = takes.action_name(what, seed)
            t0 = time.perf_counter()
            if self.kind == "VARIATION":
                action, report = takes.retarget_apply.build_action(
                    arm, joints[row], fps=takes.FPS, bone_map=self.bone_map, frame_start=frame_start,
                    action_name=name, root_mode=self.settings_snapshot["root_mode"],
                    foot_lock=self.settings_snapshot["foot_lock"], start=self.settings_snapshot["start"],
                )  # fmt: skip
                action[takes.TAKE_TAG] = name
                takes.push_to_nla(arm, action, frame_start, f"MotionCLR variation {k + 1}")
            else:
                action, report = takes.apply_joints(
                    arm, joints[row], name, self.bone_map, settings, frame_start=frame_start
                )
            meta["row"] = row
            take = takes.add_take(
                scene, arm, action, joints[row], meta, kind=self.kind, source_take=self.source_take, label=label
            )
            if self.style_action:
                take["style_action"] = self.style_action
            if self.read_activity:  # clip frames [begin, end) and strength per word, as Show Attention writes
                take["word_activity"] = json.dumps(native.load().counting.activity_of(job.result, clip_frames, row))
            total = time.perf_counter() - t0
            timing = report.get("timings_s", {}) if isinstance(report, dict) else {}
            self.timings["retarget"] += timing.get("retarget", 0.0)
            self.timings["keyframe"] += timing.get("keyframe", 0.0)
            self.timings["assign"] += max(0.0, total - timing.get("retarget", 0.0) - timing.get("keyframe", 0.0))
            made.append((take, report))
        takes.fit_scene_range(
            scene, frame_start, scene_time.scene_frame_count(clip_frames, scene_time.scene_fps(scene))
        )
        return made

    def _label(self, k):
        if self.kind == "VARIATION":
            return take_labels.variation(k + 1)
        if self.kind == "EDIT":
            return self.label or "edit"
        return take_labels.short_prompt(self.meta["prompt"])


def _snapshot(settings):
    return {"root_mode": settings.root_mode, "foot_lock": settings.foot_lock, "start": settings.start}


def new_request(prompt, seconds, **keys):
    """The request of a new take: one prompt, its length in seconds (checked here), and any other
    request keys given (seed, steps, sampler, guidance, edits); the engine fills in the rest, the
    model's defaults included (engine.request)."""
    return {"prompts": [prompt], "frames": takes.frames_for_seconds(seconds), **keys}


def prepare(context, request, *, arm=None, model="", kind="GENERATE", out_rows=None, source_take="",
            on_progress=None, reference_motions=None, threads=None):  # fmt: skip
    """Checks the request (a dict of request keys) and returns a Pending whose job is ready to run
    (sync or threaded). `out_rows`: the rows that become takes (default: the first); `threads`:
    default the add-on preference."""
    settings = context.scene.motionclr
    prompts = request.get("prompts") or [""]
    out_rows = out_rows or [0]
    if not all(isinstance(p, str) and p.strip() for p in prompts):
        raise ValueError("the prompt is empty: describe the motion, e.g. 'a person walks forward'")
    if arm is None:
        arm = takes.target_armature(context, create_preview=False)
    if arm is None:  # no rig selected and no preview yet: finish() builds the preview rig
        bone_map, preset, target_name = None, "", None
    else:
        if arm.type != "ARMATURE":
            raise ValueError(f"'{arm.name}' is not an armature")
        if arm.mode == "EDIT":
            raise ValueError(f"'{arm.name}' is in Edit Mode: switch to Object or Pose Mode to generate onto it")
        bone_map, preset = takes.bone_map_for(settings if arm.name != takes.PREVIEW_NAME else None, arm)
        target_name = arm.name
    model_path = prefs.resolved_model_path(context, model)
    engine = engine_host.engine_for(model_path)
    threads = prefs.get(context).threads if threads is None else threads
    # Strict keys, the edit plan parsed, the model's defaults filled in: a bad knob fails here,
    # naming it, before any work.
    request = engine.request(dict(request, threads=threads))
    run_request = request
    if kind == "GENERATE" and not request["capture_attention"]:
        # The last step's cross-attention tells where each word acts (the word list's "acts"
        # ranges, and the frames an emphasis keeps to: plans.build). It costs a copy of small maps;
        # the take stores the request without it.
        run_request = dict(request, capture_attention=True, capture_self=False, capture_steps=[request["steps"] - 1])
    job = engine_host.GenerationJob(engine, run_request, on_progress=on_progress, reference_motions=reference_motions)
    meta = {"prompt": request["prompts"][out_rows[0]], "request": request}
    pending = Pending(job, target_name, bone_map, preset, out_rows, meta, kind, source_take, _snapshot(settings))
    pending.read_activity = run_request is not request
    return pending


def prepare_from_settings(context, on_progress=None):
    s = context.scene.motionclr
    keys = {"seed": s.seed, "steps": s.steps, "sampler": s.sampler}
    if not s.guidance_from_model:
        keys["guidance"] = s.guidance  # else the engine gives the model file's default_guidance
    return prepare(context, new_request(s.prompt, s.seconds, **keys), on_progress=on_progress)


def active_take(context):
    s = context.scene.motionclr
    if 0 <= s.active_take < len(s.takes):
        return s.takes[s.active_take]
    return None


def word_controls(settings, take, scene=None):
    """The panel's word rows as plans.WordControl values: their scene-frame ranges become clip
    frames here, at the rate the take was keyed at (scene_time.py). A range outside the take is
    refused in scene frames and seconds."""
    scene = scene or bpy.context.scene
    fps = takes.take_fps(take, scene)

    def window(on, first, last, what):
        if not on:
            return (0, -1)
        return scene_time.clip_window(first, last, take.frame_start, take.frames, fps, what=what)

    # Where each word acts in the take (clip frames), measured at Generate or by Show Attention.
    activity = json.loads(take.get("word_activity") or "null") or []
    out = []
    for w in settings.words:
        act = activity[w.index] if 0 <= w.index < len(activity) else None
        out.append(
            plans.WordControl(
                w.index, w.text, emphasis=w.emphasis, erase=w.erase,
                erase_range=window(w.erase, w.erase_start, w.erase_end, f"'{w.text}' erase"),
                replace=w.replace, ground=w.ground,
                ground_range=window(w.ground, w.ground_start, w.ground_end, f"'{w.text}' ground"),
                phrase=w.phrase, active=act[:2] if act else None,
            )
        )  # fmt: skip
    return out


def _take_to_regenerate(context):
    take = active_take(context)
    if take is None:
        raise ValueError("no take yet: generate one first")
    return take


def edit_label(settings, take, scene):
    """The short label of the edit the word controls describe on `take` ("waves x1.4")."""
    fps = takes.take_fps(take, scene)
    style = ""
    if settings.style_take:
        _, other = takes.find_take(settings, settings.style_take)
        style = (other.label or other.name) if other is not None else settings.style_take
    elif settings.style_action is not None:
        style = settings.style_action.name
    parts = take_labels.edit_parts(
        settings.words, settings.shift_seconds, style, to_seconds=lambda f: (f - take.frame_start) / fps
    )
    return take_labels.join_parts(parts)


def take_request(context, take, model=""):
    """The take's stored request (takes.take_request), resolved by the engine: every key there."""
    engine = engine_host.engine_for(prefs.resolved_model_path(context, model))
    return engine.request(takes.take_request(take))


def _prepare_from_take(context, take, request, **kw):
    """prepare() of a replayed request of the take, onto its armature."""
    return prepare(context, request, arm=take.armature, source_take=take.name, **kw)


def style_take_motion(style, frames):
    """The style take's joints as the reference motion of an edit `frames` long: its first
    `frames` frames, or, when it is shorter, held on its last pose to that length (a style is a
    manner of moving, so the take is not stretched in time)."""
    joints = takes.load_joints(style)
    if len(joints) >= frames:
        return joints[:frames]
    return np.concatenate([joints, np.repeat(joints[-1:], frames - len(joints), axis=0)])


def prepare_edits(context, on_progress=None, model=""):
    """Regenerates the active take from its seed with the word controls, shift and style."""
    s = context.scene.motionclr
    # An edited take is edited again from its source, with the word settings as they stand: they
    # are kept after Apply Edits so they can be tweaked and applied again.
    take = takes.edit_base(s, _take_to_regenerate(context))
    engine = engine_host.engine_for(prefs.resolved_model_path(context, model))
    style_prompt = ""
    style_action = s.style_action
    if style_action is not None and s.style_take:
        raise ValueError("style from a take or from an action, not both: clear one of them")
    if style_action is not None:
        style_prompt = STYLE_MOTION_PROMPT
    if s.style_take:
        _, style = takes.find_take(s, s.style_take)
        if style is None:
            raise ValueError(f"style take '{s.style_take}' does not exist")
        style_prompt = style.prompt
    shift = int(round(s.shift_seconds * takes.FPS))
    prompts, plan, row = plans.build(
        take.prompt,
        take.frames,
        word_controls(s, take, context.scene),
        engine.tokenize,
        shift_frames=shift,
        style_prompt=style_prompt,
    )
    if not plan["edits"]:
        raise ValueError("no edits set: change a word's emphasis, erase, replace or ground it, or set a shift or style")
    references = None
    style_row = next((e["reference"] for e in plan["edits"] if e["type"] == "style"), None)
    if style_action is not None:
        arm = take.armature if take.armature is not None else takes.target_armature(context)
        bone_map, _ = takes.bone_map_for(None if arm.name == takes.PREVIEW_NAME else s, arm)
        references = {style_row: reference_motion.sample_joints(arm, style_action, bone_map, take.frames + 1)}
    elif s.style_take:
        # The style row is the style take itself (its stored joints), not its prompt sampled again
        # from other noise: the artist picked that motion.
        references = {style_row: style_take_motion(style, take.frames)}
    # The source take's request with its prompts and plan replaced: same length, seed and sampling.
    request = dict(take_request(context, take, model), prompts=prompts, edits=plan)
    pending = _prepare_from_take(
        context, take, request, model=model, kind="EDIT", out_rows=[row], on_progress=on_progress,
        reference_motions=references,
    )  # fmt: skip
    pending.style_action = style_action.name if style_action is not None else ""
    pending.label = edit_label(s, take, context.scene)
    return pending


def prepare_variations(context, on_progress=None, model=""):
    s = context.scene.motionclr
    take = _take_to_regenerate(context)
    request = take_request(context, take, model)
    prompts, plan, rows = plans.variations(take.prompt, s.variations, request["steps"])
    return _prepare_from_take(
        context, take, dict(request, prompts=prompts, edits=plan), model=model, kind="VARIATION", out_rows=rows,
        on_progress=on_progress,
    )  # fmt: skip


def run_sync(context, pending, label="MotionCLR"):
    """Background mode: runs the job in this thread, printing progress, then writes the takes."""
    pending.job.run()
    if pending.job.cancelled:
        print(f"{label}: cancelled")
    return pending.finish(context)


def print_progress(done, total):
    print(f"MotionCLR: denoising step {done}/{total}", flush=True)
