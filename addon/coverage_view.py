"""The prompt's coverage warning under the prompt field: is the text something the model knows?

The engine's cheap check (engine.coverage: one text-encoder pass per clause, no generation) runs
once per prompt text and model, and its answer is cached; the panel only ever reads the cache.
With a window the check runs on a worker thread (the first one also loads the engine, which
takes seconds) and a timer redraws the sidebar when it is done, so typing never waits for it.
Under `blender -b` there is no UI to keep live and no timer ever fires: the check runs at once.
"""

import textwrap

from . import engine_host, prefs
from .background_lookup import BackgroundLookup


def _compute(key):
    model, prompt = key
    try:
        engine = engine_host.engine_for(model)
        record = dict(engine.coverage(prompt), prompt=prompt)
        actions = engine.known_actions
        record["known_actions"] = [a["phrase"] for a in actions if not a["sequence"]]
        record["known_sequences"] = sum(1 for a in actions if a["sequence"])
    except (ImportError, FileNotFoundError, RuntimeError, ValueError) as exc:  # motionclr.Error is a ValueError
        record = {"error": str(exc)}
    return record


# (model path, prompt) -> record (engine.coverage's dict + known actions, or "error")
# _compute is looked up at each call, so a test may wrap it.
_lookups = BackgroundLookup("MotionCLR coverage", lambda key: _compute(key), size=256)
_cache = _lookups.cache  # what the panel reads (tests fill it directly)


def lookup(context, prompt):
    """The coverage record of `prompt` on the model the add-on uses, or None while it is being
    computed (the panel redraws when it is ready) or when there is nothing to check."""
    if not prompt.strip():
        return None
    try:
        model = prefs.resolved_model_path(context)
    except FileNotFoundError as exc:
        return {"error": str(exc)}
    return _lookups.get((model, prompt))


def forget():
    """Drops every cached answer (another model was chosen, or tests)."""
    _lookups.forget()


def warning_lines(record):
    """(icon, text) lines the panel shows for a record; [] when the prompt is fine. Short lines:
    the sidebar is narrow and Blender clips a long label in its middle."""
    if record is None:
        return []
    if "error" in record:
        return [("ERROR", record["error"])]
    lines = []
    if record.get("non_english"):
        lines += [("ERROR", "Not English"), ("BLANK1", "The model reads English only")]
    if record.get("flagged"):
        lines.append(("ERROR", "Unknown to this model"))
        if record["clause"] != record["prompt"].strip():  # the score comes from one part of the prompt
            lines.append(("BLANK1", f"in “{record['clause']}”"))
        lines.append(("BLANK1", f"coverage {record['score']:.2f} < {record['threshold']:.2f}"))
        lines.append(("BLANK1", "Nearest known actions:"))
        lines += [("BLANK1", f"  {n['phrase']}") for n in record["nearest"]]
        lines.append(("BLANK1", "It still generates, flagged"))
    return lines


def _chars_per_line(context):
    """About how many characters fit the sidebar (labels are not wrapped by Blender)."""
    region = getattr(context, "region", None)
    if region is None or region.width <= 0:
        return 34
    scale = context.preferences.view.ui_scale if context.preferences else 1.0
    return max(16, int(region.width / (8.0 * scale)) - 2)


def _wrapped(lines, width):
    out = []
    for icon, text in lines:
        lead = len(text) - len(text.lstrip())
        indent = " " * (lead + 2) if lead else ""  # an indented item's next lines hang under its text
        for k, part in enumerate(textwrap.wrap(text, width, subsequent_indent=indent) or [""]):
            out.append((icon if k == 0 else "BLANK1", part))
    return out


def draw(layout, context, settings, status):
    """The warning (if any) and the collapsible list of known actions, under the prompt field;
    `status` (the window manager's, not saved in files) holds the list's open/closed toggle."""
    record = lookup(context, settings.prompt)
    lines = _wrapped(warning_lines(record), _chars_per_line(context))
    if lines:
        box = layout.box()
        box.alert = True
        col = box.column(align=True)
        col.scale_y = 0.8
        for icon, text in lines:
            col.label(text=text, icon=icon)
    if record is None or "error" in record:
        return
    actions = record.get("known_actions", [])
    row = layout.row()
    row.prop(
        status,
        "show_known_actions",
        icon="TRIA_DOWN" if status.show_known_actions else "TRIA_RIGHT",
        emboss=False,
        text=f"Known actions ({len(actions)})" if record.get("checked") else "Known actions",
    )
    if not status.show_known_actions:
        return
    col = layout.column(align=True)
    col.scale_y = 0.7
    if not record.get("checked"):
        for _, text in _wrapped(
            [("", "This model carries no vocabulary (no coverage check)")], _chars_per_line(context)
        ):
            col.label(text=text)
        return
    width = _chars_per_line(context)
    for _, text in _wrapped([("", p) for p in actions], width):
        col.label(text=text)
    if record.get("known_sequences"):
        for _, text in _wrapped([("", "…and chained with “then”, e.g. walk forward, then stand still")], width):
            col.label(text=text)
