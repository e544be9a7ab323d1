"""Random attention edits for a fine-tune's teacher term: the student learns to answer an edit as
the teacher does, not only the plain prompt.

A fine-tune that teaches new wording and rare actions can keep a model's plain outputs (the
teacher term on the groups it already does well) and still lose its edits: erasing, emphasising
or grounding a phrase works through the cross-attention columns of that phrase, and a model that
has learnt to read the action from every token of the sentence no longer responds to them. So
some rows of each micro-batch are asked again with one edit of the engine's kind applied to a
random span of their caption's words, identically in teacher and student, and the student's
answer regresses onto the teacher's:

- erase: the span hidden from the other tokens in both text encoders (the frozen MiniLM and the
  model's text transformer), its columns scaled by 0.1 with weight -0.05 inside a window of the clip;
- emphasise: its columns scaled by a factor in [0, 2] over the whole clip;
- ground: the span hidden as for erase, its columns zero outside a window.

The windows are fractions of the clip (each layer's frames scaled), as the engine's are of clip
frames. The formulas are docs/editing.md's: p <- p * scale + weight on the span's columns.
"""

from __future__ import annotations

import dataclasses
import random

import torch

KINDS = ("erase", "emphasize", "ground")


@dataclasses.dataclass(frozen=True)
class RowEdit:
    """One row's edit: token positions [begin, end), the column transform and where it acts."""

    kind: str
    begin: int
    end: int
    scale: float
    weight: float
    window: tuple  # (start, end) as fractions of the clip
    inside: bool  # the transform acts inside the window (erase, emphasize) or outside it (ground)

    @property
    def isolate(self) -> bool:
        return self.kind in ("erase", "ground")


def draw(encoder, caption: str, rng: random.Random) -> RowEdit:
    """A random edit of a random span of 1-4 consecutive words of the caption."""
    words = encoder.word_spans(caption)
    if not words:
        raise ValueError(f"caption {caption!r} has no words to edit")
    first = rng.randrange(len(words))
    last = min(len(words) - 1, first + rng.randrange(4))
    begin, end = words[first].token_begin, words[last].token_end
    kind = rng.choice(KINDS)
    length = rng.uniform(0.3, 1.0)
    start = rng.uniform(0.0, 1.0 - length)
    if kind == "erase":
        return RowEdit(kind, begin, end, 0.1, -0.05, (start, start + length), True)
    if kind == "emphasize":
        return RowEdit(kind, begin, end, rng.uniform(0.0, 2.0), 0.0, (0.0, 1.0), True)
    return RowEdit(kind, begin, end, 0.0, 0.0, (start, start + length), False)


def hidden(edits: list) -> dict:
    """{row: token positions} hidden from the other tokens (the isolating edits)."""
    return {r: list(range(e.begin, e.end)) for r, e in enumerate(edits) if e.isolate}


def make_hook(edits: list, tokens: int):
    """An attention hook applying each row's edit to its cross-attention probabilities.

    Rows are positions in `edits`; the hook's `rows` argument says which of them a layer got."""
    cols = torch.zeros(len(edits), tokens)
    for r, e in enumerate(edits):
        cols[r, e.begin : e.end] = 1.0
    scale = torch.tensor([e.scale for e in edits])
    weight = torch.tensor([e.weight for e in edits])

    def hook(kind, layer, probs, rows):  # noqa: ARG001 - every cross-attention layer alike
        if kind != "cross":
            return None
        r = rows.to(torch.long).cpu()
        tq = probs.shape[2]
        frames = (torch.arange(tq, dtype=torch.float32) + 0.5) / tq  # each frame's centre, as a fraction
        acts = torch.stack([
            ((frames >= edits[i].window[0]) & (frames < edits[i].window[1])) == edits[i].inside for i in r.tolist()
        ]).float()  # [R, Tq]  # fmt: skip
        where = acts[:, :, None] * cols[r][:, None, :]  # [R, Tq, Tk]
        s = 1.0 + where * (scale[r][:, None, None] - 1.0)
        w = where * weight[r][:, None, None]
        return probs * s[:, None].to(probs) + w[:, None].to(probs)

    return hook
