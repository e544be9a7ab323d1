"""Natural-language captions for the Bandai-Namco content and style labels (caption set "bn-v3": bn-v2 with captions bounded by the encoder).

People describe one motion in many ways: "a person kicks", "somebody kicks something with his left
foot", "a human performing a kick", "kicking with the right leg". A model trained on three
templates per label follows only those, so each clip gets many paraphrases drawn from:

- verb phrases per content (CONTENT_PHRASES, third person, verb first), several verbs each;
- sentence forms: "<subject> <verb phrase>.", "<subject> is <-ing phrase>.", fragments such as
  "a human walking backwards" or "waving the right hand", lower case and without a full stop;
- subjects ("a person", "somebody", "the figure", ...), style adverbs and styled subjects;
- facts measured on the clip itself (training/data/describe.py): speed ("slowly", "quickly") against
  the content's median, the kicking foot and punching hand, raising and lowering the arms again.
  Mirrored clips are measured after mirroring, so their sides swap with the motion.

Everything is deterministic given the random generator passed in; the set is documented in
docs/training.md ("Captions").
"""

from __future__ import annotations

import random
import re

# content label -> verb phrases (third person, verb first, no subject). {side} is the measured side
# (kicking foot, punching hand) where the content has one; phrases with {side} are skipped otherwise.
CONTENT_PHRASES = {
    "walk": ["walks forward", "walks straight ahead", "strolls forward", "walks", "walks ahead",
             "walks in a straight line", "takes a walk forward", "moves forward at a walking pace",
             "goes for a walk", "paces forward", "walks forwards", "steps forward"],
    "run": ["runs forward", "jogs forward", "runs straight ahead", "runs", "jogs", "runs ahead",
            "jogs in a straight line", "runs forwards", "goes for a run"],
    "dash": ["dashes forward", "sprints forward", "runs forward very fast", "sprints", "dashes",
             "runs as fast as possible", "races forward", "sprints ahead"],
    "walk-back": ["walks backward", "steps backwards", "walks backwards", "moves backwards",
                  "walks in reverse", "backs up", "goes backwards", "retreats backwards"],
    "walk-left": ["walks to the left", "moves sideways to the left", "steps to the left",
                  "sidesteps to the left", "walks leftward", "shuffles to the left"],
    "walk-right": ["walks to the right", "moves sideways to the right", "steps to the right",
                   "sidesteps to the right", "walks rightward", "shuffles to the right"],
    "walk-turn-left": ["walks and turns left", "walks forward and turns to the left", "turns left while walking",
                       "walks in a curve to the left", "makes a left turn while walking", "walks and veers left",
                       "walks forward, turning left"],
    "walk-turn-right": ["walks and turns right", "walks forward and turns to the right", "turns right while walking",
                        "walks in a curve to the right", "makes a right turn while walking", "walks and veers right",
                        "walks forward, turning right"],
    "stand": ["stands still", "stands in place", "stands without moving", "stays still", "stands there",
              "remains standing in place", "stands idle", "stands there doing nothing", "holds still",
              "stands upright and waits", "waits in place", "stands motionless"],
    "bow": ["bows", "bows politely", "takes a bow", "bends forward in a bow", "bows down", "bows the head and body",
            "makes a polite bow", "bends at the waist to bow", "does a bow", "bows respectfully"],
    "bye": ["waves goodbye", "waves a hand to say bye", "says goodbye with a wave", "waves farewell",
            "waves a hand goodbye", "bids farewell with a wave"],
    "byebye": ["waves bye-bye", "waves goodbye several times", "keeps waving goodbye",
               "waves goodbye over and over", "waves bye enthusiastically"],
    "guide": ["points the way", "gestures to guide someone", "shows someone the way with a hand",
              "points in a direction", "guides someone with a hand gesture", "shows the way"],
    "respond": ["responds to someone", "reacts with a gesture", "answers with a small gesture",
                "responds with a hand gesture", "gives a reply with a gesture"],
    "call": ["calls someone over", "beckons someone to come", "calls out to someone",
             "waves someone over", "beckons with a hand", "calls to someone"],
    "punch": ["punches", "throws a punch", "punches forward", "punches with the {side} hand",
              "throws a punch with the {side} fist", "performs a punch with the {side} hand",
              "punches the air", "jabs with the {side} arm", "does a punch", "boxes", "throws punches",
              "punches with the {side} arm", "performs a punch"],
    "kick": ["kicks", "kicks forward", "does a kick", "kicks with the {side} foot", "performs a kick",
             "kicks something", "kicks something with the {side} foot", "performs a kick with the {side} foot",
             "kicks with the {side} leg", "kicks the air", "kicks out with the {side} leg", "delivers a kick"],
    "slash": ["slashes with a sword", "swings a sword", "makes a slashing attack", "slashes",
              "swings a blade", "attacks with a sword", "cuts with a sword", "performs sword slashes"],
    "dance-long": ["dances", "performs a dance", "dances energetically", "dances around", "does a dance"],
    "dance-short": ["dances", "does a short dance", "performs a little dance", "dances around", "does a dance",
                    "dances to music", "performs dance moves", "dances energetically"],
    "wave-both-hands": ["waves both hands", "waves with both hands", "waves both arms",
                        "waves both hands above the head", "waves with both arms in the air",
                        "waves both hands back and forth"],
    "wave-left-hand": ["waves the left hand", "waves with the left hand", "waves the left arm",
                       "waves the left hand above the head", "waves with the left arm raised",
                       "waves hello with the left hand"],
    "wave-right-hand": ["waves the right hand", "waves with the right hand", "waves the right arm",
                        "waves the right hand above the head", "waves with the right arm raised",
                        "waves hello with the right hand"],
    "raise-up-both-hands": ["raises both hands", "lifts both arms up", "raises both arms over the head",
                            "raises both arms and lowers them again", "lifts the hands above the head",
                            "puts both hands up", "raises both hands and puts them back down",
                            "lifts both arms above the head and brings them down",
                            "raises both arms up in the air"],
    "raise-up-left-hand": ["raises the left hand", "lifts the left arm up", "puts the left hand up",
                           "raises the left arm and lowers it again", "lifts the left hand above the head",
                           "raises the left hand and puts it back down", "holds the left hand up"],
    "raise-up-right-hand": ["raises the right hand", "lifts the right arm up", "puts the right hand up",
                            "raises the right arm and lowers it again", "lifts the right hand above the head",
                            "raises the right hand and puts it back down", "holds the right hand up"],
}  # fmt: skip

# Third-person verb -> -ing form, for every verb that starts a phrase above (a test checks this).
VERB_ING = {
    "walks": "walking", "strolls": "strolling", "takes": "taking", "moves": "moving", "goes": "going",
    "paces": "pacing", "steps": "stepping", "runs": "running", "jogs": "jogging", "dashes": "dashing",
    "sprints": "sprinting", "races": "racing", "backs": "backing", "retreats": "retreating",
    "sidesteps": "sidestepping", "shuffles": "shuffling", "turns": "turning", "makes": "making",
    "stands": "standing", "stays": "staying", "remains": "remaining", "holds": "holding",
    "waits": "waiting", "bows": "bowing", "bends": "bending", "does": "doing", "waves": "waving",
    "says": "saying", "bids": "bidding", "keeps": "keeping", "points": "pointing", "gestures": "gesturing",
    "shows": "showing", "guides": "guiding", "responds": "responding", "reacts": "reacting",
    "answers": "answering", "gives": "giving", "calls": "calling", "beckons": "beckoning",
    "punches": "punching", "throws": "throwing", "performs": "performing", "jabs": "jabbing",
    "boxes": "boxing", "kicks": "kicking", "delivers": "delivering", "slashes": "slashing",
    "swings": "swinging", "attacks": "attacking", "cuts": "cutting", "dances": "dancing",
    "raises": "raising", "lifts": "lifting", "puts": "putting", "lowers": "lowering", "brings": "bringing",
    "veers": "veering",
}  # fmt: skip

# style label -> (adverbial phrases, subjects that carry the style)
STYLE_PHRASES = {
    "normal": (["", "normally", "casually", "in a normal way"], []),
    "happy": (["happily", "cheerfully", "joyfully"], ["a happy person", "a cheerful man"]),
    "sad": (["sadly", "gloomily", "in a sad way"], ["a sad person", "an unhappy woman"]),
    "angry": (["angrily", "furiously", "in an angry way"], ["an angry person", "an angry man"]),
    "proud": (["proudly", "confidently"], ["a proud person", "a confident man"]),
    "not-confident": (["timidly", "hesitantly", "without confidence", "shyly"], ["a shy person", "a timid woman"]),
    "masculinity": (["in a masculine way", "boldly"], ["a macho man"]),
    "masculine": (["in a masculine way", "boldly", "in a manly way"], ["a macho man", "a manly guy"]),
    "feminine": (["in a feminine way", "gracefully", "elegantly"], ["a graceful woman", "an elegant lady"]),
    "childish": (["like a child", "playfully"], ["a child", "a kid"]),
    "youthful": (["youthfully", "with youthful energy", "in a lively way"], ["a young person", "a teenager"]),
    "old": (["like an old man", "slowly like an elderly person"], ["an old man", "an elderly woman"]),
    "elderly": (["like an elderly person", "like an old person", "with a stoop"],
                ["an elderly man", "an old woman", "an old person"]),
    "tired": (["tiredly", "wearily"], ["a tired person", "a weary man"]),
    "exhausted": (["in an exhausted way", "wearily", "as if exhausted"], ["an exhausted person", "a tired woman"]),
    "active": (["energetically", "vigorously", "actively"], ["an energetic person", "an active man"]),
    "musical": (["rhythmically", "theatrically"], ["a performer", "a musical actor"]),
    "giant": (["heavily like a giant", "with big heavy movements"], ["a giant", "a huge heavy man"]),
    "chimpira": (["like a thug", "with a swagger"], ["a thug", "a street punk"]),
}  # fmt: skip

SUBJECTS = ["a person", "someone", "a man", "a woman", "the person", "a human", "somebody", "the figure",
            "a figure", "a character", "the man", "the woman", "a guy", "an individual", "the character",
            "a person", "a person", "someone"]  # fmt: skip

# Speed words for clips clearly slower or faster than their content's median (build_dataset).
SPEED_WORDS = {"slow": ["slowly", "at a slow pace", "very slowly"], "fast": ["quickly", "fast", "at a brisk pace"]}
NUMBER_WORDS = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
                "eleven", "twelve"]  # fmt: skip


# The text encoder reads at most 30 word pieces (32 positions with [CLS] and [SEP]); a longer
# caption would be cut silently in training and rejected by the engine at generation time (a
# three-part composition of long phrases reached 34). The builder installs a word-piece counter
# (set_length_check); without one, captions are limited by words, which is stricter.
MAX_PIECES = 30
_pieces = None


def set_length_check(count_pieces) -> None:
    """Installs a function text -> number of word pieces (None restores the word-count bound)."""
    global _pieces
    _pieces = count_pieces


def fits(text: str) -> bool:
    if _pieces is not None:
        return _pieces(text) <= MAX_PIECES
    return len(re.findall(r"\w+|[^\w\s]", text)) <= MAX_PIECES * 3 // 4


def content_phrases(content: str, facts: dict | None = None) -> list:
    """The content's verb phrases, with the measured side filled in (side phrases dropped if unknown)."""
    if content not in CONTENT_PHRASES:
        raise KeyError(f"no caption phrases for content label {content!r}")
    side = (facts or {}).get("side")
    out = []
    for p in CONTENT_PHRASES[content]:
        if "{side}" in p:
            if side:
                out.append(p.replace("{side}", side))
        else:
            out.append(p)
    return out


def ing_form(phrase: str) -> str:
    """'walks forward' -> 'walking forward'."""
    match = re.match(r"(\w+)\s*(.*)", phrase)
    verb, rest = match.group(1), phrase[len(match.group(1)) :]
    if verb not in VERB_ING:
        raise KeyError(f"no -ing form for {verb!r} (add it to VERB_ING)")
    # A second verb after "and" follows ("raising both arms and lowering them again").
    rest = re.sub(r"\band (\w+)", lambda m: "and " + VERB_ING.get(m.group(1), m.group(1)), rest)
    return VERB_ING[verb] + rest


def _capitalise(text: str) -> str:
    return text[0].upper() + text[1:]


def _sentence(subject: str, verb: str, adverb: str = "") -> str:
    text = f"{subject} {verb}" + (f" {adverb}" if adverb else "")
    return _capitalise(text) + "."


def _speed_adverb(facts: dict, rng: random.Random) -> str:
    pace = facts.get("pace")
    return rng.choice(SPEED_WORDS[pace]) if pace in SPEED_WORDS else ""


def _one_caption(content: str, style: str, facts: dict, rng: random.Random) -> str:
    verbs = content_phrases(content, facts)
    adverbs, styled_subjects = STYLE_PHRASES.get(style, ([""], []))
    verb = rng.choice(verbs)
    if rng.random() < 0.35:  # "waves his right hand", "kicks with their left foot"
        verb = _POSSESSIVE.sub(lambda m: rng.choice(["his", "her", "their"]) + " " + m.group(1), verb)
    subject = rng.choice(styled_subjects) if styled_subjects and rng.random() < 0.3 else rng.choice(SUBJECTS)
    adverb = rng.choice(adverbs) if rng.random() < 0.6 else ""
    if not adverb and rng.random() < 0.5:
        adverb = _speed_adverb(facts, rng)
    form = rng.random()
    if form < 0.5:  # "A person walks forward happily."
        return _sentence(subject, verb, adverb)
    if form < 0.7:  # "A person is walking forward."
        return _sentence(subject, "is " + ing_form(verb), adverb)
    if form < 0.85:  # "a human walking backwards" (a fragment, as crowd workers often type)
        text = f"{subject} {ing_form(verb)}" + (f" {adverb}" if adverb else "")
        return text if rng.random() < 0.5 else _capitalise(text) + "."
    text = ing_form(verb) + (f" {adverb}" if adverb else "")  # "walking forward" / "Kicking."
    return text if rng.random() < 0.5 else _capitalise(text) + "."


def clip_captions(content: str, style: str, rng: random.Random, count: int = 6, facts: dict | None = None) -> list:
    """Several distinct paraphrases for one labelled clip."""
    facts = facts or {}
    out = []
    for _ in range(count * 6):
        cap = _one_caption(content, style, facts, rng)
        if cap not in out and fits(cap):
            out.append(cap)
        if len(out) == count:
            break
    return out


def bare_subject_captions(key: str, count: int = 4) -> list:
    """Captions that name only the figure ("A person.", "someone"), for standing clips.

    They define the empty action as standing still. The attention edits rely on it: erasing or
    grounding a phrase hides it from the prompt, which leaves about "a person"; a model that never
    saw a subject alone reads that as any pose (on the bn-v4 fine-tune the arms stayed 0.1-0.24 m
    from a standing pose), and an erased raise kept up to 1.9x the raise. Drawn from a generator
    seeded by the clip's id, so the other clips' captions are those of bn-v4 unchanged."""
    rng = random.Random(f"bare-subject:{key}")
    out = []
    while len(out) < count:
        subject = rng.choice(SUBJECTS)
        text = _capitalise(subject) + "." if rng.random() < 0.5 else subject
        if text not in out:
            out.append(text)
    return out


def plain_captions(content: str, key: str, facts: dict | None = None, count: int = 3) -> list:
    """The plainest sentences for a clip: "A person raises both hands.", "a person walks forward".

    The paraphrase generator gives a style adverb to 60 % of captions and spreads the rest over
    eighteen subjects, possessives and four sentence forms, so the sentence most people type first
    was rare (bn-v5: "a person walks forward" 3 times in 3,792 walk captions, "a person bows" never)
    and a fine-tune followed it less well than the paraphrases. Every clip therefore also gets the
    content's first phrase in the plainest form and a few other phrases with "a person", with or
    without capital and full stop. Drawn from a generator seeded by the clip's id, so the clip's
    other captions are unchanged (caption set bn-v6)."""
    rng = random.Random(f"plain:{key}")
    phrases = content_phrases(content, facts)
    out = [_sentence("a person", phrases[0])]
    for _ in range(count * 6):
        if len(out) == count:
            break
        text = "a person " + rng.choice(phrases)
        text = _capitalise(text) + "." if rng.random() < 0.5 else text
        if text not in out and fits(text):
            out.append(text)
    return out


def is_bare_subject(text: str) -> bool:
    """True for a caption that is only a subject (bare_subject_captions): it names no action."""
    return text.strip().rstrip(".").lower() in SUBJECTS


def composition_captions(contents: list, style: str, rng: random.Random, count: int = 4, facts=None) -> list:
    """Captions such as "A person walks forward, then waves the right hand."."""
    adverbs, _ = STYLE_PHRASES.get(style, ([""], []))
    facts = facts or [{} for _ in contents]
    out = []
    for _ in range(count * 6):
        verbs = [rng.choice(content_phrases(c, f)) for c, f in zip(contents, facts)]
        if len(verbs) == 2:
            joiner = rng.choice([", then ", " and then ", ", then ", ", and then ", " then ", ", after that "])
            body = verbs[0] + joiner + verbs[1]
        else:
            body = f"{verbs[0]}, then {verbs[1]}, and then {verbs[2]}"
        adverb = rng.choice(adverbs) if rng.random() < 0.5 else ""
        cap = _sentence(rng.choice(SUBJECTS), body, adverb)
        if cap not in out and fits(cap):
            out.append(cap)
        if len(out) == count:
            break
    return out


# Locomotion ending in a stand: "takes four steps forward and stops", "runs, then stands still".
_STOP_VERBS = {
    "walk": ["walks forward", "walks", "takes {n} steps forward", "walks {n} steps forward", "takes {n} steps"],
    "run": ["runs forward", "runs", "jogs forward", "runs {n} steps", "takes {n} running steps"],
    "dash": ["sprints forward", "dashes forward", "runs very fast"],
    "walk-back": ["walks backwards", "takes {n} steps backwards", "steps backwards"],
    "walk-left": ["walks to the left", "takes {n} steps to the left", "steps to the left"],
    "walk-right": ["walks to the right", "takes {n} steps to the right", "steps to the right"],
    "walk-turn-left": ["walks and turns left", "turns left while walking"],
    "walk-turn-right": ["walks and turns right", "turns right while walking"],
}  # fmt: skip
_STOP_ENDINGS = ["and stops", "and then stops", "and comes to a stop", ", then stands still", "and stops walking",
                 ", then stops and stands", "before stopping", "and then stands still"]  # fmt: skip
_START_OPENINGS = ["stands still, then", "stands for a moment and then", "waits, then", "stands still and then"]


def stop_captions(content: str, steps: int, style: str, rng: random.Random, count: int = 6, starts=False) -> list:
    """Captions for a locomotion crop followed by standing (or, with starts, standing first)."""
    adverbs, _ = STYLE_PHRASES.get(style, ([""], []))
    number = [NUMBER_WORDS[steps], str(steps)] if 1 <= steps < len(NUMBER_WORDS) else []
    verbs = [v for v in _STOP_VERBS[content] if "{n}" not in v or number]
    out = []
    for _ in range(count * 6):
        verb = rng.choice(verbs).replace("{n}", rng.choice(number) if number else "")
        if content == "walk" and "{n}" not in verb and "step" in verb and steps == 1:
            continue
        if starts:
            opening = rng.choice(_START_OPENINGS)
            body = f"{opening} {verb}"
        else:
            ending = rng.choice(_STOP_ENDINGS)
            if ending.endswith("stops walking") and not content.startswith("walk"):
                ending = "and stops"
            body = verb + ("" if ending.startswith(",") else " ") + ending
        adverb = rng.choice(adverbs) if rng.random() < 0.3 else ""
        if rng.random() < 0.2 and not starts:  # "a man walking forward and stopping"
            cap = f"{rng.choice(SUBJECTS)} {_ENDING_ING.sub(lambda m: VERB_ING[m.group(1)], ing_form(body))}"
        else:
            cap = _sentence(rng.choice(SUBJECTS), body, adverb)
        if cap not in out and fits(cap):
            out.append(cap)
        if len(out) == count:
            break
    return out


_ENDING_ING = re.compile(r"\b(stops|stands|comes)\b")
VERB_ING.update({"stops": "stopping", "comes": "coming"})
_SIDE = re.compile(r"\b(left|right)\b")
_POSSESSIVE = re.compile(r"\bthe (left|right)\b")


def swap_sides(text: str) -> str:
    return _SIDE.sub(lambda m: "right" if m.group(1) == "left" else "left", text)


def mirror_content(content: str) -> str:
    if "left" in content:
        return content.replace("left", "right")
    if "right" in content:
        return content.replace("right", "left")
    return content
