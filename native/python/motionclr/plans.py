"""Edit plans for the engine from per-word controls: the prompts (rows) and the plan of an edited
generation, and of variations.

Pure Python (no compiled module). Row layout of an edited generation:

  row 0            the take's own prompt: the reference that replacement and shifting read from
  row E            the edited motion, the one that becomes the new take
  row S (optional) the style source (its prompt, or a real motion passed as a reference motion)

With only per-word edits (emphasis, erase, grounding) or a style, no reference is needed and
E = 0. The style row comes after the edited one because the engine draws x_T row by row from the
seed: row 0 of an edit then starts from the take's own noise, and a style keeps the take's actions
(with the style row first, the edited row started from other noise and a walk-then-wave came back
without its wave: issue 15, item 11).

The edits follow docs/editing.md: words are addressed by their index in the row's word list,
frame windows are clip frames [begin, end).
"""

import json

from .words import phrase_span


def emphasis_scale(emphasis):
    """The emphasize edit's scale for an emphasis of -0.5..+0.5 (0: no change).

    Multiplicative (p * (1 + 2w)): on the default model it raises the action's energy
    monotonically over -0.5..+0.5 for more verbs than the released additive p + w does
    (docs/editing.md, "Measured effects")."""
    return max(0.0, 1.0 + 2.0 * float(emphasis))


# An emphasised word whose measured activity covers less than this share of the take acts beside
# other actions (a walk, then a wave): its emphasis is kept to those frames (see build()).
LOCAL_SHARE = 0.8


class WordControl:
    """One word's controls, as plain data (the add-on's word rows mirror it).
    phrase: erase and ground act on the word's whole phrase (phrase_span), not the word alone.
    active: the clip frames [begin, end) where the word acts in the take (its cross-attention at
    least counting.ACTIVE of its peak), or None when not measured."""

    def __init__(self, index, text, emphasis=0.0, erase=False, erase_range=(0, -1), replace="", ground=False,
                 ground_range=(0, -1), phrase=True, active=None):  # fmt: skip
        self.phrase = bool(phrase)
        self.active = None if active is None else (int(active[0]), int(active[1]))
        self.index = int(index)
        self.text = text
        self.emphasis = float(emphasis)
        self.erase = bool(erase)
        self.erase_range = (int(erase_range[0]), int(erase_range[1]))
        self.replace = replace.strip()
        self.ground = bool(ground)
        self.ground_range = (int(ground_range[0]), int(ground_range[1]))


def _window(frame_range, frames):
    begin, end = frame_range
    if end < 0 or end > frames:
        end = frames
    begin = max(0, begin)
    if end <= begin:
        raise ValueError(f"empty frame range [{begin}, {end}) for a clip of {frames} frames")
    return [begin, end]


def _acts_locally(c, frames):
    if c.active is None:
        return False
    begin, end = max(0, c.active[0]), min(frames, c.active[1])
    return 0 < end - begin < LOCAL_SHARE * frames


def edited_prompt(prompt, words, controls):
    """The prompt with every 'replace with' applied; returns (text, char offset map per word)."""
    pieces = []
    cursor = 0
    starts = {}
    by_index = {c.index: c for c in controls}
    out_len = 0
    for i, w in enumerate(words):
        gap = prompt[cursor : w["char_begin"]]
        pieces.append(gap)
        out_len += len(gap)
        starts[i] = out_len
        c = by_index.get(i)
        text = c.replace if c is not None and c.replace else prompt[w["char_begin"] : w["char_end"]]
        pieces.append(text)
        out_len += len(text)
        cursor = w["char_end"]
    pieces.append(prompt[cursor:])
    return "".join(pieces), starts


def _index_at(words, char_begin):
    for j, w in enumerate(words):
        if w["char_begin"] == char_begin:
            return j
    raise ValueError(f"internal: no word starts at character {char_begin}")


def build(prompt, frames, controls, tokenize, shift_frames=0, style_prompt=""):
    """Returns (prompts, plan dict, edited row index). `tokenize` is engine.tokenize; `controls`
    are WordControl values (or anything with their fields); `frames` is the clip's length."""
    words = tokenize(prompt)["words"]
    for c in controls:
        if not 0 <= c.index < len(words):
            raise ValueError(f"word {c.index} ('{c.text}') is not in the prompt '{prompt}'")
    replaced = [c for c in controls if c.replace]
    new_prompt, starts = edited_prompt(prompt, words, controls)
    needs_reference = bool(replaced) or shift_frames != 0
    # Erasing part of a plain take keeps the rest of it: the unedited prompt runs as row 0 (the
    # same noise as the take) and the erased row follows it outside the window (engine "anchor").
    partial_erase = any(c.erase and _window(c.erase_range, frames) != [0, frames] for c in controls)
    # Emphasising a word that acts on part of the take changes that part only, the same way: the
    # other actions of the prompt (the walk before "waves") keep their frames. Over the whole take
    # the scale moves the entire take towards the word, and the walk stopped (issue 15, item 11).
    local = {c.index: _window(c.active, frames) for c in controls if c.emphasis != 0.0 and _acts_locally(c, frames)}
    anchored = (partial_erase or bool(local)) and not needs_reference and not style_prompt
    prompts = [prompt] if needs_reference or anchored else []
    prompts.append(new_prompt)  # the prompt itself when nothing is replaced
    edited = len(prompts) - 1
    style_row = -1
    if style_prompt:
        style_row = len(prompts)
        prompts.append(style_prompt)
    new_words = tokenize(new_prompt)["words"] if replaced else words

    def ref(i):  # word i of the prompt, as an index into the edited row's own word list
        return _index_at(new_words, starts[i]) if replaced else i

    def span(c):  # the word indices an erase or a grounding of c acts on, in the prompt's words
        return range(*phrase_span(words, c.index)) if c.phrase else range(c.index, c.index + 1)

    edits = []
    seen = set()  # (kind, word, frames): a word in two ticked phrases with one range is edited once

    def per_word(kind, c, frames, **once):  # `once`: knobs only the first edit of a range carries
        for i in span(c):
            if (kind, i, tuple(frames)) in seen:
                continue
            extra = {} if (kind, tuple(frames)) in seen else once
            seen.update({(kind, i, tuple(frames)), (kind, tuple(frames))})
            edits.append({"type": kind, "word": ref(i), "frames": frames, "rows": [edited], **extra})

    for c in replaced:
        edits.append({"type": "replace", "reference": 0, "rows": [edited], "word": c.replace})
    if shift_frames:
        edits.append({"type": "shift", "reference": 0, "rows": [edited], "offset": float(shift_frames)})
    if style_row >= 0:
        edits.append({"type": "style", "reference": style_row, "rows": [edited]})
    for c in controls:
        if c.emphasis != 0.0:
            emphasis = {
                "type": "emphasize",
                "word": ref(c.index),
                "scale": emphasis_scale(c.emphasis),
                "rows": [edited],
            }
            if anchored and c.index in local:
                # Anchored, the scale still spreads into the other tokens (engine "spread"), so it
                # is as strong inside the window as over a whole take.
                emphasis.update(frames=local[c.index], anchor=0)
            edits.append(emphasis)
        if c.ground:
            per_word("ground", c, _window(c.ground_range, frames))
        if c.erase:
            # One anchor per erased range: the other words erased there share its window.
            per_word("erase", c, _window(c.erase_range, frames), **({"anchor": 0} if anchored else {}))
    return prompts, {"mode": "clean", "edits": edits}, edited


def variations(prompt, count, steps, seed=200):
    """N variations of a take: rows 1..N are chunk-shuffled versions of row 0 (the example).

    The shuffle acts at one denoising step half-way through (the released code's step 5 of 10),
    scaled to the take's step count."""
    if count < 1:
        raise ValueError("at least one variation is needed")
    at = min(steps - 1, steps // 2)
    prompts = [prompt] * (count + 1)
    plan = {"mode": "clean", "edits": [{"type": "variations", "example": 0, "rows": list(range(1, count + 1)),
                                        "steps": [at, at + 1], "seed": int(seed)}]}  # fmt: skip
    return prompts, plan, list(range(1, count + 1))


def dumps(plan):
    return json.dumps(plan, sort_keys=True)
