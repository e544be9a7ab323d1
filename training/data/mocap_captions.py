"""Caption files for imported motion capture, and short descriptions turned into sentences.

A captions file is TSV or CSV with a header naming at least `file` and `text`; optional `start`
and `end` (seconds) cut a sub-clip; any other column (CMU's `source`) is kept. Several rows per
file are allowed. Free sentences ("A person hops forward ...") are used as written. Terse trial
descriptions ("playground - climb, jump down") are a context before " - " and a comma list of
actions in the order they happen; they become one sentence in that order ("a person climbs, then
jumps down"), in a few wordings. Sides and verbs are kept as written.
"""

from __future__ import annotations

import csv
import pathlib
import re

# Leading verbs CMU-style descriptions use (base form); others are treated as noun phrases.
VERBS = set(
    "walk run jog jump hop climb sit stand dangle rock lower lift raise bend scoop rise punch strike kick "
    "wash turn balance dance spin step skip march stretch reach pick put throw catch dribble shoot swing "
    "wave push pull crawl roll fall lie get look carry drag squat lean twist shake stomp swim fold".split()
)
ADVERBS = {"forward", "forwards", "backward", "backwards", "sideways", "around", "back", "up", "down"}
NOUNS = {"swordplay": "fights with a sword", "basketball": "plays basketball", "boxing": "boxes"}
SUBJECTS = ("a person", "someone", "a man", "the person")
JOINERS = (", then ", ", and then ", ", after that ")


class CaptionError(ValueError):
    pass


def read_captions(path: pathlib.Path) -> tuple[dict, list]:
    """file name -> list of {text, start, end, source, line}; and the rejected rows (line, reason)."""
    path = pathlib.Path(path)
    text = path.read_text(encoding="utf-8-sig")
    dialect = "excel-tab" if "\t" in text.splitlines()[0] else "excel"
    rows = list(csv.reader(text.splitlines(), dialect=dialect))
    if not rows:
        raise CaptionError(f"{path}: empty captions file")
    head = [h.strip().lower() for h in rows[0]]
    if "file" not in head or "text" not in head:
        raise CaptionError(f"{path}:1: the header must name the columns 'file' and 'text' (found {head})")
    out, rejected = {}, []
    for line, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        rec = dict(zip(head, (c.strip() for c in row)))
        if not rec.get("file") or not rec.get("text"):
            rejected.append({"where": f"{path}:{line}", "reason": "row without a file or a text"})
            continue
        try:
            start = float(rec["start"]) if rec.get("start") else None
            end = float(rec["end"]) if rec.get("end") else None
        except ValueError:
            rejected.append({"where": f"{path}:{line}", "reason": "start/end are not numbers of seconds"})
            continue
        if start is not None and end is not None and end <= start:
            rejected.append({"where": f"{path}:{line}", "reason": f"end {end} s is not after start {start} s"})
            continue
        key = pathlib.Path(rec["file"]).name
        out.setdefault(key, []).append(
            {"text": rec["text"], "start": start, "end": end, "source": rec.get("source", ""), "line": line}
        )
    return out, rejected


def is_description(text: str, source: str = "") -> bool:
    """A terse description (to be rewritten) rather than a sentence (used as written)."""
    if "description" in source:
        return True
    if source:
        return False
    return not text.rstrip().endswith(".") and not text[:1].isupper()


def third_person(verb: str) -> str:
    if verb.endswith(("s", "sh", "ch", "x", "z", "o")):
        return verb + "es"
    if verb.endswith("y") and verb[-2:-1] not in "aeiou":
        return verb[:-1] + "ies"
    return verb + "s"


def _from_ing(word: str) -> str | None:
    if not word.endswith("ing") or len(word) < 5:
        return None
    stem = word[:-3]
    if len(stem) > 2 and stem[-1] == stem[-2] and stem[-1] not in "ls":
        stem = stem[:-1]  # running -> run
    return stem if stem in VERBS else (stem + "e" if stem + "e" in VERBS else stem)


def action_phrase(action: str) -> str:
    """One action of a description -> a third-person verb phrase ("lower self to ground" ->
    "lowers themselves to the ground")."""
    words = action.strip().lower().replace("self", "themselves").split()
    if not words:
        return ""
    words = [("the ground" if w == "ground" and (i == 0 or words[i - 1] not in ("the", "a")) else w)
             for i, w in enumerate(words)]  # fmt: skip
    first = words[0].split("/")[0]
    if first in NOUNS and len(words) == 1:
        return NOUNS[first]
    if first in VERBS:
        return " ".join([third_person(first)] + words[1:])
    ing = _from_ing(first)
    if ing:
        return " ".join([third_person(ing)] + words[1:])
    # "forward jumps": an adverb before a verb -> "jumps forward"
    if first in ADVERBS and len(words) >= 2 and words[1].rstrip("s") in VERBS:
        return " ".join([third_person(words[1].rstrip("s"))] + words[2:] + [first])
    manner = {"slow": "slowly", "brisk": "briskly", "fast": "fast", "quick": "quickly"}
    if first in manner and len(words) == 2 and words[1] in VERBS:  # "slow walk" -> "walks slowly"
        return f"{third_person(words[1])} {manner[first]}"
    if words[-1].endswith("s"):  # a plural noun phrase takes no article ("does pirouettes")
        return "does " + " ".join(words)
    return "does " + ("an " if first[0] in "aeiou" else "a ") + " ".join(words)


def describe(text: str) -> tuple[list, str]:
    """(verb phrases in order, context) of a description."""
    context, _, body = text.partition(" - ") if " - " in text else ("", "", text)
    actions = []
    for part in body.split(","):
        alternatives = part.strip().split("/") if "/" in part and " " not in part.strip() else [part]
        actions.append(action_phrase(alternatives[0]))  # "run/jog": the first name of the action
    return [a for a in actions if a], context.strip().lower()


def _base_form(verb: str) -> str:
    """Third person to base form: jumps -> jump, punches -> punch, dances -> dance."""
    if re.search(r"(ch|sh|ss|x)es$", verb):
        return verb[:-2]
    return verb[:-1] if verb.endswith("s") and not verb.endswith("ss") else verb


def action_key(sentence: str) -> str:
    """The first action a training sentence names, as a short key for balancing draws per action:
    "a person climbs, then sits on a playground." -> "climb"; "a man does a crossover dribble,
    then shoots." -> "dribble" (after "does", the action is the phrase's last word); a free
    sentence gives its first word after the subject ("A person hops forward ..." -> "hop")."""
    s = sentence.lower().strip().rstrip(".")
    for subject in SUBJECTS + ("the man", "a woman", "the woman", "person"):
        if s.startswith(subject + " "):
            s = s[len(subject) + 1 :]
            break
    clause = re.split(r",| then | and | while | on | with ", s, maxsplit=1)[0]
    words = re.findall(r"[a-z][a-z'-]*", clause)
    if not words:
        return "other"
    word = words[0]
    if word in ("is", "are", "was") and len(words) > 1:  # "someone is walking slowly"
        word = words[1]
    elif word in ("does", "do", "performs") and len(words) > 1:  # "does a crossover dribble"
        word = words[-1]
    ing = _from_ing(word)
    return ing if ing in VERBS else _base_form(word)


def description_sentences(text: str) -> list:
    """Training sentences for a description: the actions in their order, several wordings."""
    actions, context = describe(text)
    if not actions:
        return []
    if context == "dance" and not any(a.startswith("dances") for a in actions):
        actions = ["dances"] + actions
    where = {"playground": " on a playground"}.get(context, "")
    out = []
    for k, subject in enumerate(SUBJECTS):
        joiner = JOINERS[k % len(JOINERS)]
        body = joiner.join(actions) if len(actions) > 1 else actions[0]
        out.append(f"{subject} {body}{where if k % 2 == 0 else ''}.")
    # a slash in the description ("run/jog") names the same action twice: say it both ways
    for part in re.findall(r"\b(\w+)/(\w+)\b", text):
        if len(actions) == 1 and part[1] in VERBS:
            out.append(f"a person {third_person(part[1])}.")
    return list(dict.fromkeys(out))


def mirror_text(text: str) -> str:
    """Swaps left and right, keeping the case (captions of a left/right-mirrored clip)."""
    swap = {"left": "right", "right": "left", "Left": "Right", "Right": "Left"}
    return re.sub(r"\b(left|right|Left|Right)\b", lambda m: swap[m.group(1)], text)
