"""Reference of the engine's coverage check (native/src/text/coverage.cpp): how well a prompt is
covered by what a model was trained on, and whether it is English at all.

    prompt --clauses--> "a person walks forward" | "sits down"
           --MiniLM, mean over real tokens, L2--> one unit vector per clause
           --max cosine to the model's stored caption clauses--> a score per clause
    prompt score = the worst clause's score; nearest known actions = the worst clause's best three

A prompt is scored by its worst clause because a sequence is only as known as its least known
step: "walks forward then does a cartwheel" must warn although "walks forward" is in the data.

The C++ engine computes exactly this (tests/python/test_coverage.py checks clause splits, language
verdicts and scores against it); the calibration (training/coverage.py --calibrate) uses this
module, so the threshold it picks is the one the engine applies.
"""

from __future__ import annotations

import numpy as np

# Sequence words that start a new clause. "and" alone does not ("walks and turns left" is one
# action of the data), "and then" does.
_CLAUSE_WORDS = (("then",), ("after", "that"))
_SENTENCE_ENDS = ".!?"
_SPACES = " \t\r\n"


def _wordish(ch: str) -> bool:
    """A character that belongs to a word: ASCII letters and digits, the apostrophe, any non-ASCII
    character (so the split never cuts through a word of another script)."""
    return ch.isascii() and (ch.isalnum() or ch == "'") or not ch.isascii()


def _trim(clause: str) -> str:
    """Strips spaces and commas, and the "and" of "and then" / ", and after that"."""
    text = clause.strip(_SPACES + ",")
    while True:
        low = text.lower()
        if low.endswith(" and") or low == "and":
            text = text[:-3].rstrip(_SPACES + ",")
        elif low.startswith("and "):
            text = text[4:].lstrip(_SPACES + ",")
        else:
            return text


def _words(text: str) -> list[tuple[int, int, str]]:
    """(begin, end, lower-case text) of each word: each run of _wordish characters."""
    words = []
    i = 0
    while i < len(text):
        if _wordish(text[i]):
            j = i
            while j < len(text) and _wordish(text[j]):
                j += 1
            words.append((i, j, text[i:j].lower()))
            i = j
        else:
            i += 1
    return words


def split_clauses(prompt: str) -> list[str]:
    """The prompt's clauses: cut at ';', at '.', '!' or '?' followed by a space or the end, and
    before the words "then" and "after that". Clauses without any letter are dropped; a prompt
    with none (say "then.") is one clause, itself, trimmed."""
    words = _words(prompt)
    cuts = []  # (cut begin, resume at)
    for k, (begin, _end, _text) in enumerate(words):
        for phrase in _CLAUSE_WORDS:
            if tuple(w[2] for w in words[k : k + len(phrase)]) == phrase:
                cuts.append((begin, words[k + len(phrase) - 1][1]))
    for i, ch in enumerate(prompt):
        if ch == ";" or (ch in _SENTENCE_ENDS and (i + 1 == len(prompt) or prompt[i + 1] in _SPACES)):
            cuts.append((i, i + 1))
    cuts.sort()
    clauses, start = [], 0
    for begin, resume in cuts:
        if begin < start:
            continue
        clauses.append(prompt[start:begin])
        start = resume
    clauses.append(prompt[start:])
    out = [c for c in (_trim(c) for c in clauses) if any(_letter(ch) for ch in c)]
    return out or [_trim(prompt) or prompt]


def _letter(ch: str) -> bool:
    return ch.isascii() and ch.isalpha() or not ch.isascii()


# --- language -----------------------------------------------------------------------------------

# Common words of English motion prompts: function words and the usual subjects and body words.
ENGLISH_WORDS = frozenset(
    "a an the and then with to of in on at is are his her their its he she they it someone somebody "
    "person man woman guy human figure character while up down over for from by as after before back "
    "left right forward forwards backward backwards hand hands arm arms foot feet leg legs both".split()
)
# Function words (and the word "person" / "man" / "woman") of the Latin-script languages people
# most often type instead: Spanish, French, German, Italian, Portuguese, Dutch. None is an
# English word a motion prompt would use.
FOREIGN_WORDS = frozenset(
    # Spanish
    "el la los las un una unos unas y de del con por para se su sus que en al luego hacia persona hombre "
    "mujer es "
    # French
    "le les une des et du avec sur dans il elle puis au aux vers personne homme femme est "
    # German
    "der die das ein eine einen einem und mit auf dann sich zu nach er sie ist den dem im mann frau "
    # Italian
    "lo gli di che poi si nel della uomo donna e "
    # Portuguese
    "o os um uma com do da em depois pessoa homem mulher "
    # Dutch
    "het een".split()
)

# Code points that are neither letters of a non-Latin script nor Latin: punctuation, symbols,
# emoji, private use (they are ignored when the scripts are counted).
_NEUTRAL_RANGES = (
    (0x2000, 0x2BFF),
    (0x2E00, 0x2E7F),
    (0x3000, 0x303F),
    (0xE000, 0xF8FF),
    (0xFE00, 0xFE6F),
    (0xFF00, 0xFF20),
    (0xFF3B, 0xFF40),
    (0xFF5B, 0xFF65),
    (0x1F000, 0x1FAFF),
)


def _latin(cp: int) -> bool:
    ascii_letter = 0x41 <= cp <= 0x5A or 0x61 <= cp <= 0x7A
    return ascii_letter or (0xC0 <= cp <= 0x24F and cp not in (0xD7, 0xF7)) or 0x1E00 <= cp <= 0x1EFF


def _other_script(cp: int) -> bool:
    return cp >= 0x370 and not any(lo <= cp <= hi for lo, hi in _NEUTRAL_RANGES)


def detect_language(prompt: str) -> tuple[bool, str]:
    """(non_english, reason). Non-English when letters of non-Latin scripts outnumber Latin ones,
    or when words of other languages (FOREIGN_WORDS, or words with accented Latin letters)
    outnumber the English ones (ENGLISH_WORDS)."""
    latin = sum(_latin(ord(ch)) for ch in prompt)
    other = sum(_other_script(ord(ch)) for ch in prompt)
    if other > latin:
        return True, "it is written in a non-Latin script"
    english = foreign = 0
    words, current = [], ""
    for ch in prompt + " ":  # runs of Latin letters
        if _latin(ord(ch)):
            current += ch
        elif current:
            words.append(current)
            current = ""
    for word in words:
        low = word.lower() if word.isascii() else word
        if low in ENGLISH_WORDS:
            english += 1
        elif low in FOREIGN_WORDS or not word.isascii():
            foreign += 1
    if foreign > english:
        return True, "it looks like another language"
    return False, ""


# --- scoring ------------------------------------------------------------------------------------


def sentence_embeddings(encoder, texts: list[str], batch: int = 128) -> np.ndarray:
    """Mean of MiniLM's last hidden states over the real tokens ([CLS] and [SEP] included, as
    sentence-transformers' all-MiniLM-L6-v2 pools), L2-normalised: float32 [len(texts), 384]."""
    import torch

    out = []
    for i in range(0, len(texts), batch):
        feats, mask = encoder.encode(list(texts[i : i + batch]))
        m = mask.to(feats.dtype).unsqueeze(-1)
        mean = (feats * m).sum(1) / m.sum(1)
        out.append(torch.nn.functional.normalize(mean, dim=-1).numpy().astype(np.float32))
    return np.concatenate(out) if out else np.zeros((0, encoder.dim), np.float32)


_LEFT_WORDS = frozenset(("left", "leftward", "leftwards"))
_RIGHT_WORDS = frozenset(("right", "rightward", "rightwards"))


def side_of(text: str) -> str | None:
    """'left' or 'right' when a text names exactly one side (whole words, ASCII case-insensitive),
    else None. MiniLM barely tells the sides apart (waving the left hand scores 0.949 against the
    right-hand captions, 0.924 against the left-hand ones), so coverage does not leave it to the
    embedding: a clause that names one side is not matched with the other side's actions."""
    words = {w for _, _, w in _words(text)}
    left, right = bool(words & _LEFT_WORDS), bool(words & _RIGHT_WORDS)
    return None if left == right else ("left" if left else "right")


class Vocabulary:
    """The stored caption clauses of a model: unit vectors [N, D] and each row's action."""

    def __init__(self, embeddings: np.ndarray, actions: list[dict], threshold: float):
        self.embeddings = np.asarray(embeddings, np.float32)
        self.actions = actions  # [{"content", "phrase", "rows": [begin, end)}], rows contiguous
        self.threshold = float(threshold)
        self.row_action = np.empty(len(self.embeddings), np.int64)
        for a, action in enumerate(actions):
            begin, end = action["rows"]
            self.row_action[begin:end] = a
        # The content label's words too: "walk-turn-left" may come with a phrase in other words.
        self.sides = [side_of(a["content"] + " " + a.get("phrase", a["content"])) for a in actions]

    def action_scores(self, vector: np.ndarray) -> np.ndarray:
        """Best cosine per action for one unit vector."""
        sims = self.embeddings @ np.asarray(vector, np.float32)
        best = np.full(len(self.actions), -np.inf, np.float32)
        np.maximum.at(best, self.row_action, sims)
        return best

    def clause_scores(self, vector: np.ndarray, clause: str) -> np.ndarray:
        """action_scores, with an action that names the other side than the clause at -inf
        (unless every action does)."""
        best = self.action_scores(vector)
        side = side_of(clause)
        if side is not None:
            other = [s is not None and s != side for s in self.sides]
            if not all(other):
                best[np.asarray(other, bool)] = -np.inf
        return best

    def score(self, prompt: str, embed, top: int = 3) -> dict:
        """The coverage record of one prompt; embed(list of texts) -> unit vectors."""
        clauses = split_clauses(prompt)
        vectors = embed(clauses)
        worst = None
        clause_actions = []  # each clause's best action, in order (the action adapter routes by them)
        for clause, vector in zip(clauses, vectors):
            per_action = self.clause_scores(vector, clause)
            clause_actions.append(self.actions[int(np.argmax(per_action))]["content"])
            score = float(per_action.max())
            if worst is None or score < worst[1]:
                worst = (clause, score, per_action)
        clause, score, per_action = worst
        order = [a for a in sorted(range(len(self.actions)), key=lambda a: (-per_action[a], a))[:top]
                 if np.isfinite(per_action[a])]  # fmt: skip
        non_english, reason = detect_language(prompt)
        return {
            "score": score,
            "threshold": self.threshold,
            "flagged": score < self.threshold,
            "clause": clause,
            "clauses": clauses,
            "clause_actions": clause_actions,
            "nearest": [(self.actions[a]["content"], self.actions[a]["phrase"], float(per_action[a])) for a in order],
            "non_english": non_english,
            "language_reason": reason,
        }


def adapter_on(record: dict, adapter_actions) -> bool:
    """Whether a model's action adapter runs for a prompt: some clause's nearest action is one of
    its actions (a sequence that ends in a kick needs the kick's channels)."""
    return not set(adapter_actions).isdisjoint(record["clause_actions"])
