"""Scene-level settings of the MotionCLR panel, the takes list and the word controls.

Everything hangs off bpy.types.Scene.motionclr so it is saved with the .blend and restored by undo.
"""

import bpy

from .native import constants

FPS, MIN_SECONDS, MAX_SECONDS = constants.FPS, constants.MIN_SECONDS, constants.MAX_SECONDS

SAMPLERS = (
    ("dpmpp", "DPM++ 2M", "DPM-Solver++ 2M with Karras sigmas (default)"),
    ("ddim", "DDIM", "Deterministic DDIM"),
    ("dpmpp-sde", "DPM++ SDE", "Stochastic DPM-Solver++; more varied"),
)


class MOTIONCLR_PG_word(bpy.types.PropertyGroup):
    """Controls of one word of the active take's prompt (its index in engine.tokenize's words)."""

    index: bpy.props.IntProperty(name="Index", default=0, min=0)
    text: bpy.props.StringProperty(name="Word")
    emphasis: bpy.props.FloatProperty(
        name="Emphasis",
        description="Scales this word's attention, and its share in the other words, by 1 + 2 x value: "
        "-0.5 removes the word, +0.5 doubles it",
        default=0.0, min=-0.5, soft_max=0.5, max=2.0, step=5,
    )  # fmt: skip
    erase: bpy.props.BoolProperty(name="Erase", description="Remove this word's action in the frame range")
    erase_start: bpy.props.IntProperty(name="From", description="First frame (scene frames)", default=1)
    erase_end: bpy.props.IntProperty(name="To", description="Last frame (scene frames)", default=250)
    replace: bpy.props.StringProperty(name="Replace with", description="Regenerate with this text instead")
    ground: bpy.props.BoolProperty(name="Ground", description="Let this word act only in the frame range")
    ground_start: bpy.props.IntProperty(name="From", default=1)
    ground_end: bpy.props.IntProperty(name="To", default=250)
    phrase: bpy.props.BoolProperty(
        name="Whole phrase",
        description="Erase and ground this word together with the words after it, up to the next 'and', 'then' or "
        "punctuation: on the default model 'both hands' alone still means raising them",
        default=True,
    )
    show: bpy.props.BoolProperty(name="Show controls", default=False)
    # When the word acts (scene frames, from Show Attention's cross-attention): its attention is at
    # least 65 % of its peak there. active_end < active_start: not measured yet.
    active_start: bpy.props.IntProperty(name="Acts from", default=0)
    active_end: bpy.props.IntProperty(name="Acts to", default=-1)
    activity: bpy.props.FloatProperty(
        name="Activity", description="The word's peak attention relative to the prompt's strongest word",
        subtype="FACTOR", min=0.0, max=1.0,
    )  # fmt: skip


class MOTIONCLR_PG_bone_override(bpy.types.PropertyGroup):
    joint: bpy.props.StringProperty(name="Joint")
    bone: bpy.props.StringProperty(name="Bone")


class MOTIONCLR_PG_bone_row(bpy.types.PropertyGroup):
    """One engine joint of a rig's bone map, as detected and as the artist fixed it (Rig panel)."""

    joint: bpy.props.StringProperty(name="Joint")
    bone: bpy.props.StringProperty(name="Bone", description="The rig's bone that plays this joint")
    # What detection picked: a row whose bone differs from it is the artist's fix and wins over a
    # fresh detection (a renamed preset or a new user preset does not undo it).
    detected: bpy.props.StringProperty(name="Detected bone")
    how: bpy.props.EnumProperty(
        name="Found by",
        items=(
            ("exact", "Name", "The preset names this bone exactly"),
            ("loose", "Similar name", "The name matches ignoring case and . _ - separators"),
            ("topology", "Chain", "No name matched: the bone continues the chain of the joint above it"),
            ("missing", "Not found", "No bone of the rig matched"),
        ),  # fmt: skip
        default="missing",
    )
    confidence: bpy.props.FloatProperty(name="Confidence", subtype="FACTOR", min=0.0, max=1.0)
    required: bpy.props.BoolProperty(name="Required")
    alternatives: bpy.props.StringProperty(name="Also matches", description="Other bones that match this joint")
    skip: bpy.props.BoolProperty(
        name="Skip", description="Leave this joint out of the map: its bone keeps its rest pose (optional joints only)"
    )


class MOTIONCLR_PG_bone_map(bpy.types.PropertyGroup):
    """A rig's detected and edited bone map, kept on the armature object (saved with the rig)."""

    rows: bpy.props.CollectionProperty(type=MOTIONCLR_PG_bone_row)
    active: bpy.props.IntProperty(name="Active joint", default=0)
    preset: bpy.props.StringProperty(name="Detected preset")
    confidence: bpy.props.FloatProperty(name="Confidence", subtype="FACTOR", min=0.0, max=1.0)


class MOTIONCLR_PG_take(bpy.types.PropertyGroup):
    """One generated take. The engine's joints are kept in the custom property "joints" (a flat
    float array, [frames, 22, 3] in HumanML3D coordinates) so it can be re-applied or exported;
    the request it was made from is kept whole in request_json (takes.take_request reads it)."""

    prompt: bpy.props.StringProperty(name="Prompt")
    # The engine request as run (result["request"]: prompts, frames, seed, sampler, guidance, edit
    # plan, ...), JSON. Edits, variations and the attention view replay it with the keys they change.
    request_json: bpy.props.StringProperty(
        name="Request", description="The engine request this take was made from (JSON)"
    )
    # What the take is, in a few words ("waves x1.4", "variation 2"); the user may rename it. The
    # take's name stays its action's name, which other settings refer to.
    label: bpy.props.StringProperty(name="Label", description="A short name of this take (double-click to rename)")
    frames: bpy.props.IntProperty(name="Frames")  # of the stored joints
    # Takes saved before request_json kept these instead; read only for those (takes.take_request).
    seed: bpy.props.IntProperty(name="Seed")
    steps: bpy.props.IntProperty(name="Steps")
    sampler: bpy.props.StringProperty(name="Sampler")
    guidance: bpy.props.FloatProperty(name="Guidance")
    edit_plan: bpy.props.StringProperty(name="Edit plan", description="JSON edit plan used (empty: none)")
    prompts_json: bpy.props.StringProperty(description="JSON list of the prompts (rows) of the generation")
    row: bpy.props.IntProperty(description="Which row of the generation this take is")
    kind: bpy.props.EnumProperty(
        items=(("GENERATE", "Generated", ""), ("EDIT", "Edited", ""), ("VARIATION", "Variation", "")),
        default="GENERATE",
    )
    source_take: bpy.props.StringProperty(name="Source take", description="Take this one was edited from")
    status: bpy.props.EnumProperty(
        items=(("NEW", "New", ""), ("ACCEPTED", "Accepted", ""), ("REJECTED", "Rejected", "")), default="NEW"
    )
    action: bpy.props.PointerProperty(type=bpy.types.Action, name="Action")
    armature: bpy.props.PointerProperty(type=bpy.types.Object, name="Armature")
    preset: bpy.props.StringProperty(name="Rig preset")
    frame_start: bpy.props.IntProperty(name="First frame", default=1)
    seconds_engine: bpy.props.FloatProperty(name="Engine time (s)")


def _preset_items(self, context):
    from . import takes  # imported late: a broken preset file must not block registration

    items = [("AUTO", "Auto-detect", "Pick the preset that matches the rig's bone names")]
    try:
        for name in sorted(takes.all_presets().keys()):
            items.append((name, name, f"Bone names of the {name} preset"))
    except Exception as exc:  # noqa: BLE001 - the list must draw even when a preset file is broken
        print(f"MotionCLR: could not list rig presets: {exc}")
    _preset_items.cache = items  # Blender needs the strings kept alive
    return items


def model_guidance(context):
    """What "Model's guidance" means for the model file, as the panel says it: its default
    guidance ("1.25"), and the guidance a fine-tune gave the actions it added (metadata
    action_guidance: "1.25; new actions 2.5"); None when the engine is not loaded yet (never
    loads: the panel draws this)."""
    from . import engine_host, model_view, prefs  # imported late: this module must register without the engine

    try:
        engine = engine_host.cached_engine(prefs.resolved_model_path(context))
    except FileNotFoundError:
        return None
    if engine is None:
        return None
    text = format(engine.request()["guidance"], "g")
    new = (model_view.lookup(context) or {}).get("new_action_guidance")
    return text + ("; new actions " + " / ".join(format(g, "g") for g in new) if new else "")


def _start_guidance_at_model(self, context):
    """Unticking "Model's guidance" starts the value at the model's own, which the engine reads
    from the model file (loaded here if it is not yet)."""
    if self.guidance_from_model:
        return
    from . import engine_host, prefs

    try:
        self.guidance = engine_host.engine_for(prefs.resolved_model_path(context)).request()["guidance"]
    except (FileNotFoundError, ImportError, ValueError) as exc:  # motionclr.Error is a ValueError
        print(f"MotionCLR: the model's guidance is not known: {exc}")


class MOTIONCLR_PG_settings(bpy.types.PropertyGroup):
    prompt: bpy.props.StringProperty(
        name="Prompt", description="What the character does", default="a person walks forward, then waves the right hand."
    )  # fmt: skip
    seconds: bpy.props.FloatProperty(
        name="Length", description="Seconds of motion (20 fps)", default=6.0, min=MIN_SECONDS, max=MAX_SECONDS,
        unit="TIME_ABSOLUTE", subtype="TIME_ABSOLUTE",
    )  # fmt: skip
    seed: bpy.props.IntProperty(name="Seed", default=1, min=0)
    steps: bpy.props.IntProperty(name="Steps", description="Denoising steps", default=10, min=1, max=1000)
    sampler: bpy.props.EnumProperty(name="Sampler", items=SAMPLERS, default="dpmpp")
    guidance_from_model: bpy.props.BoolProperty(
        name="Model's guidance",
        description="Use the classifier-free guidance the model file recommends (its default_guidance); untick "
        "to set your own",
        default=True,
        update=_start_guidance_at_model,
    )
    guidance: bpy.props.FloatProperty(
        name="Guidance",
        description="Classifier-free guidance scale: higher gives a stronger text match and edits, but sinking, "
        "shuffling feet. Starts at the model's own value",
        min=0.0,
        soft_max=10.0,
    )
    takes: bpy.props.CollectionProperty(type=MOTIONCLR_PG_take)
    active_take: bpy.props.IntProperty(name="Active take", default=-1)
    words: bpy.props.CollectionProperty(type=MOTIONCLR_PG_word)
    words_take: bpy.props.StringProperty(description="Take whose prompt the word controls belong to")
    active_word: bpy.props.IntProperty(name="Active word", default=0)
    # Names of the timeline markers Show on Timeline made, so the next press replaces only those.
    word_markers: bpy.props.StringProperty(description="JSON: word index -> [start marker, end marker]")
    shift_seconds: bpy.props.FloatProperty(
        name="Shift", description="Move the motion later (negative: earlier) in time", default=0.0,
        soft_min=-5.0, soft_max=5.0, unit="TIME_ABSOLUTE", subtype="TIME_ABSOLUTE",
    )  # fmt: skip
    variations: bpy.props.IntProperty(name="Variations", default=2, min=1, max=8)
    style_take: bpy.props.StringProperty(name="Style from take", description="Take whose style (prompt) to transfer")
    style_action: bpy.props.PointerProperty(
        type=bpy.types.Action, name="Style from action",
        description="An existing animation of the rig whose way of moving is transferred (played on the take's rig)",
    )  # fmt: skip
    preset: bpy.props.EnumProperty(name="Rig preset", items=_preset_items)
    bone_overrides: bpy.props.CollectionProperty(type=MOTIONCLR_PG_bone_override)
    user_preset_name: bpy.props.StringProperty(name="Preset name", default="my_rig")
    root_mode: bpy.props.EnumProperty(
        name="Root motion",
        items=(
            ("full", "Full", "Travel and height"),
            ("in_place", "In place", "No horizontal travel"),
            ("vertical", "Vertical only", "Height only"),
        ),  # fmt: skip
        default="full",
    )
    foot_lock: bpy.props.BoolProperty(name="Foot lock", description="Pin feet while in contact", default=True)
    start: bpy.props.EnumProperty(
        name="Start",
        items=(
            ("rig", "Where the rig stands", "Start at the rig's place, the body turned to face where the rig faces"),
            ("world", "World", "The motion's own coordinates: from the world origin, its forward along -Y"),
        ),  # fmt: skip
        default="rig",
    )


class MOTIONCLR_PG_status(bpy.types.PropertyGroup):
    """Window-manager state of a running generation (not saved in files)."""

    running: bpy.props.BoolProperty(default=False)
    progress: bpy.props.FloatProperty(name="Progress", subtype="PERCENTAGE", min=0.0, max=100.0, precision=0)
    message: bpy.props.StringProperty()
    show_known_actions: bpy.props.BoolProperty(
        name="Known actions", description="List the actions the model was trained on", default=False
    )
    show_vocabulary: bpy.props.BoolProperty(
        name="Vocabulary", description="List the action phrases the model knows (its coverage check)", default=False
    )


classes = (
    MOTIONCLR_PG_word,
    MOTIONCLR_PG_bone_override,
    MOTIONCLR_PG_bone_row,
    MOTIONCLR_PG_bone_map,
    MOTIONCLR_PG_take,
    MOTIONCLR_PG_settings,
    MOTIONCLR_PG_status,
)


def register_pointers():
    bpy.types.Scene.motionclr = bpy.props.PointerProperty(type=MOTIONCLR_PG_settings)
    bpy.types.WindowManager.motionclr_status = bpy.props.PointerProperty(type=MOTIONCLR_PG_status)
    bpy.types.Object.motionclr_bones = bpy.props.PointerProperty(type=MOTIONCLR_PG_bone_map)


def unregister_pointers():
    del bpy.types.Object.motionclr_bones
    del bpy.types.WindowManager.motionclr_status
    del bpy.types.Scene.motionclr
