"""The Model sub-panel: which model file the add-on uses, its model card and its vocabulary.

Everything shown comes from the engine (engine.info: the file's metadata `model_name`,
`license`, `attribution`, `finetune`, the text encoder it found; engine.known_actions: the
vocabulary of the coverage check), so a fine-tuned model shows its own name, licence and the
actions its data added. The engine is loaded once per model (engine_host); with a window that
happens on a worker thread and the sidebar is redrawn when it is done, as for the coverage check,
so a draw never waits. Under `blender -b` it is loaded at once.
"""

import json
import os

from . import engine_host, paths, prefs
from .background_lookup import BackgroundLookup


def _key(model):
    try:
        return model, os.path.getmtime(model)
    except OSError:
        return model, None


def describe(engine):
    """What the panel shows of a loaded engine: name, file, licence, vocabulary."""
    info = engine.info
    meta = info.get("metadata") or {}
    path = info["model_path"]
    actions = info.get("known_actions") or []
    finetune = meta.get("finetune", "")
    single = {a["content"]: a["phrase"] for a in actions if not a["sequence"]}
    # The adapter's single actions by phrase (its "then stand still" sequences are not listed).
    # Phrases are listed once: an imported library names many takes alike ("a person walks").
    adapter = list(dict.fromkeys(single[c] for c in info.get("adapter_actions") or [] if c in single))
    return {
        "path": path,
        "file": os.path.basename(path),
        "name": meta.get("model_name") or os.path.splitext(os.path.basename(path))[0],
        "licence": meta.get("license", ""),
        "attribution": meta.get("attribution", ""),
        "fine_tuned": bool(finetune),
        "text_encoder": info.get("text_encoder_path", ""),
        "has_vocabulary": bool(info.get("has_vocabulary")),
        "phrases": list(dict.fromkeys(a["phrase"] for a in actions if not a["sequence"])),
        "sequences": sum(1 for a in actions if a["sequence"]),
        # The actions an action adapter (docs/training.md) was trained for; empty: none.
        "adapter": adapter,
        # The guidance a fine-tune gave the actions it added (metadata action_guidance, checked
        # by the engine when it loaded the file); empty: every prompt runs at the default.
        "new_action_guidance": sorted(set(json.loads(meta.get("action_guidance") or "{}").values())),
        "default": os.path.abspath(path) == os.path.abspath(paths.default_model_path() or "/nonexistent"),
    }


def _compute(key):
    try:
        return describe(engine_host.engine_for(key[0]))
    except (ImportError, OSError, RuntimeError, ValueError) as exc:  # motionclr.Error is a ValueError
        return {"error": str(exc), "path": key[0], "file": os.path.basename(key[0])}


# (model path, mtime) -> info dict, or {"error": ...}
# _compute is looked up at each call, so a test may wrap it.
_lookups = BackgroundLookup("MotionCLR model", lambda key: _compute(key))
_cache = _lookups.cache  # what the panel reads (tests fill it directly)


def lookup(context):
    """The model's info dict, None while the engine is being loaded, {"error": ...} when the
    model cannot be found or loaded."""
    try:
        model = prefs.resolved_model_path(context)
    except FileNotFoundError as exc:
        return {"error": str(exc), "path": "", "file": ""}
    return _lookups.get(_key(model))


def forget():
    _lookups.forget()


def licence_lines(info):
    """The licence note under Generate: the model card's licence (the bundled default note
    before the engine is loaded). A non-commercial licence says so in words."""
    if info is None or "error" in info:
        return ["Weights: " + paths.WEIGHTS_LICENCE, "Trained on Bandai-Namco data: non-commercial use"]
    licence = info.get("licence") or "licence not stated in the model file"
    short = licence.split(" (", 1)[0]
    lines = ["Weights: " + short]
    if "NC" in short.replace("-", " ").split() or "non-commercial" in licence.lower():
        lines.append("Non-commercial use only")
    return lines


ADAPTER_NAMED = 12  # the adapter's actions named in the box; the vocabulary list has them all


def info_lines(info):
    """(icon, text) lines of the Model box, before the vocabulary."""
    if info is None:
        return [("TIME", "Loading the model…")]
    if "error" in info:
        return [("ERROR", info["file"] or "No model"), ("BLANK1", info["error"])]
    lines = [("FILE_3D", info["name"]), ("FILE", info["file"] + (" (bundled)" if info["default"] else ""))]
    if info["fine_tuned"]:
        lines.append(("BLANK1", "fine-tuned"))
    lines.append(("INFO", "Licence: " + (info["licence"] or "not stated in the model file")))
    if info["attribution"]:
        lines.append(("BLANK1", "Attribution: " + info["attribution"]))
    lines.append(("BLANK1", "Text encoder: " + os.path.basename(info["text_encoder"])))
    if info.get("adapter"):
        named = info["adapter"][:ADAPTER_NAMED]
        more = len(info["adapter"]) - len(named)
        lines.append(("BLANK1", "Added channels for: " + ", ".join(named) + (f" and {more} more" if more else "")))
    return lines


def vocabulary_lines(info):
    """The vocabulary: the action phrases the model knows (its coverage check's)."""
    if info is None or "error" in info:
        return []
    if not info["has_vocabulary"]:
        return ["This model carries no vocabulary (no coverage check)"]
    out = list(info["phrases"])
    if info["sequences"]:
        out.append(f"…and {info['sequences']} sequences chained with “then”")
    return out


def draw(layout, context, status):
    from . import coverage_view  # the same narrow-sidebar wrapping

    info = lookup(context)
    width = coverage_view._chars_per_line(context)
    col = layout.column(align=True)
    col.scale_y = 0.8
    for icon, text in coverage_view._wrapped(info_lines(info), width):
        col.label(text=text, icon=icon)
    vocab = vocabulary_lines(info)
    if not vocab:
        return
    count = len(info["phrases"]) if info.get("has_vocabulary") else 0
    layout.prop(
        status,
        "show_vocabulary",
        icon="TRIA_DOWN" if status.show_vocabulary else "TRIA_RIGHT",
        emboss=False,
        text=f"Vocabulary ({count} actions)" if count else "Vocabulary",
    )
    if not status.show_vocabulary:
        return
    box = layout.box()
    col = box.column(align=True)
    col.scale_y = 0.7
    for _, text in coverage_view._wrapped([("", t) for t in vocab], width - 2):
        col.label(text=text)
