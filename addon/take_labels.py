"""Short labels of takes ("walks forward…", "waves x1.4", "erase 'waves' 3-6 s", "variation 2") and
the readable lines of a take's edit plan for its details.

Pure Python (no bpy). A label says what a take IS in a few words, so it fits the takes list and an
Action name (Blender cuts ID names at 63 bytes; a prompt plus " [seed 3 edit]" used to end as
"a pers… edit"). The full prompt and plan stay on the take and are shown in its details.
"""

import json

from .native import plans

# Subjects the prompts start with; the label drops them (every take has one).
_SUBJECTS = ("a person", "the person", "someone", "a man", "a woman", "the man", "the woman", "he", "she")
PROMPT_CHARS = 32  # a generated take's label: the prompt up to about this many characters
LABEL_CHARS = 40  # an edit's label: its parts up to about this many characters, then "+N more"


def short_prompt(prompt, limit=PROMPT_CHARS):
    """The prompt without its subject, cut at a word boundary: 'walks forward, then waves…'."""
    text = " ".join(prompt.split())
    low = text.lower()
    for subject in _SUBJECTS:
        if low.startswith(subject + " "):
            text = text[len(subject) + 1 :]
            break
    text = text.rstrip(".!? ")
    if len(text) <= limit:
        return text or prompt.strip()
    cut = text[: limit + 1].rsplit(" ", 1)[0].rstrip(",;: ")  # a word ending at the limit stays
    return (cut or text[:limit]) + "…"


def _num(x):
    return f"{round(float(x), 1):g}"


def _span(first, last, to_seconds):
    """A scene-frame range as seconds of the take: '3-6 s'."""
    a, b = to_seconds(first), to_seconds(last + 1)
    return f"{_num(a)}-{_num(b)} s"


def edit_parts(controls, shift_seconds=0.0, style_name="", to_seconds=None):
    """One short phrase per edit. controls: objects with text, emphasis, erase/erase_start/erase_end,
    replace, ground/ground_start/ground_end (the panel's word rows; ranges in scene frames);
    to_seconds(scene frame) -> seconds from the take's start."""
    to_seconds = to_seconds or (lambda f: f)
    parts = []
    for c in controls:
        if c.replace:
            parts.append(f"'{c.text}' → '{c.replace.strip()}'")
        if c.emphasis:
            parts.append(f"{c.text} x{plans.emphasis_scale(c.emphasis):.2g}")
        if c.erase:
            parts.append(f"erase '{c.text}' {_span(c.erase_start, c.erase_end, to_seconds)}")
        if c.ground:
            parts.append(f"'{c.text}' at {_span(c.ground_start, c.ground_end, to_seconds)}")
    if shift_seconds:
        parts.append(f"shift {shift_seconds:+.1f} s")
    if style_name:
        parts.append(f"style of {style_name}")
    return parts


def join_parts(parts, limit=LABEL_CHARS):
    """'waves x1.4, erase 'walks' 0-2 s' or, when that is long, 'waves x1.4 +2 more'."""
    if not parts:
        return "edit"
    text = ", ".join(parts)
    if len(text) <= limit or len(parts) == 1:
        return text
    return f"{parts[0]} +{len(parts) - 1} more"


def variation(k):
    return f"variation {k}"


def unique(label, existing):
    """label, or 'label (2)', 'label (3)'… when another take already has it."""
    taken = set(existing)
    if label not in taken:
        return label
    n = 2
    while f"{label} ({n})" in taken:
        n += 1
    return f"{label} ({n})"


def plan_lines(plan_json, prompts=()):
    """The edit plan as readable lines, e.g. "emphasize word 3 ('waves') x1.4", "erase word 3
    clip frames 60-120"; words are named from the edited row's prompt when it is given."""
    if not plan_json:
        return []
    try:
        plan = json.loads(plan_json)
    except ValueError:
        return [plan_json]
    lines = []
    for e in plan.get("edits", []):
        kind = e.get("type", "?")
        bits = [kind]
        if "word" in e:
            bits.append(f"word {e['word']!r}" if isinstance(e["word"], str) else f"word {e['word']}")
        if "scale" in e:
            bits.append(f"x{e['scale']:.3g}")
        if "frames" in e:
            bits.append(f"clip frames {e['frames'][0]:g}-{e['frames'][1]:g}")
        if "offset" in e:
            bits.append(f"by {e['offset']:g} clip frames")
        if "reference" in e and kind in ("style", "style_transfer", "replace"):  # the engine writes one for all kinds
            ref = e["reference"]
            name = prompts[ref] if 0 <= ref < len(prompts) else ref
            bits.append(f"from {name!r}" if isinstance(name, str) else f"from row {name}")
        if "rows" in e and kind == "variations":
            bits.append(f"rows {e['rows']}")
        lines.append(" ".join(str(b) for b in bits))
    return lines
