"""Natural-language captions for the Bandai-Namco content and style labels.

Each clip gets several paraphrases (like HumanML3D's several captions per motion): different
subjects, verbs and ways of expressing the style. Mirrored clips get their sides swapped.
Everything is deterministic given the random generator passed in.
"""

from __future__ import annotations

import random
import re

# content label -> verb phrases (third person, no subject)
CONTENT_PHRASES = {
    "walk": ["walks forward", "walks straight ahead", "strolls forward", "takes a few steps forward"],
    "run": ["runs forward", "jogs forward", "runs straight ahead"],
    "dash": ["dashes forward", "sprints forward", "runs forward very fast"],
    "walk-back": ["walks backward", "steps backwards", "walks backwards"],
    "walk-left": ["walks to the left", "moves sideways to the left", "steps to the left"],
    "walk-right": ["walks to the right", "moves sideways to the right", "steps to the right"],
    "walk-turn-left": ["walks and turns left", "walks forward and turns to the left", "turns left while walking"],
    "walk-turn-right": ["walks and turns right", "walks forward and turns to the right", "turns right while walking"],
    "bow": ["bows", "bows politely", "takes a bow", "bends forward in a bow"],
    "bye": ["waves goodbye", "waves a hand to say bye", "says goodbye with a wave"],
    "byebye": ["waves bye-bye", "waves goodbye several times", "keeps waving goodbye"],
    "guide": ["points the way", "gestures to guide someone", "shows someone the way with a hand"],
    "respond": ["responds to someone", "reacts with a gesture", "answers with a small gesture"],
    "call": ["calls someone over", "beckons someone to come", "calls out to someone"],
    "punch": ["punches", "throws a punch", "punches forward"],
    "kick": ["kicks", "kicks forward", "does a kick"],
    "slash": ["slashes with a sword", "swings a sword", "makes a slashing attack"],
    "dance-long": ["dances", "performs a dance", "dances energetically"],
    "dance-short": ["dances", "does a short dance", "performs a little dance"],
    "wave-both-hands": ["waves both hands", "waves with both hands", "waves both arms"],
    "wave-left-hand": ["waves the left hand", "waves with the left hand", "waves the left arm"],
    "wave-right-hand": ["waves the right hand", "waves with the right hand", "waves the right arm"],
    "raise-up-both-hands": ["raises both hands", "lifts both arms up", "raises both arms over the head"],
    "raise-up-left-hand": ["raises the left hand", "lifts the left arm up", "puts the left hand up"],
    "raise-up-right-hand": ["raises the right hand", "lifts the right arm up", "puts the right hand up"],
}

# style label -> (adverbial phrases, subjects that carry the style)
STYLE_PHRASES = {
    "normal": (["", "normally", "casually"], []),
    "happy": (["happily", "cheerfully", "joyfully"], ["a happy person", "a cheerful man"]),
    "sad": (["sadly", "gloomily"], ["a sad person", "an unhappy woman"]),
    "angry": (["angrily", "furiously"], ["an angry person", "an angry man"]),
    "proud": (["proudly", "confidently"], ["a proud person", "a confident man"]),
    "not-confident": (["timidly", "hesitantly", "without confidence"], ["a shy person", "a timid woman"]),
    "masculinity": (["in a masculine way", "boldly"], ["a macho man"]),
    "masculine": (["in a masculine way", "boldly"], ["a macho man"]),
    "feminine": (["in a feminine way", "gracefully"], ["a graceful woman"]),
    "childish": (["like a child", "playfully"], ["a child", "a kid"]),
    "youthful": (["youthfully", "with youthful energy"], ["a young person", "a teenager"]),
    "old": (["like an old man", "slowly like an elderly person"], ["an old man", "an elderly woman"]),
    "elderly": (["like an elderly person", "slowly like an old man"], ["an elderly man", "an old woman"]),
    "tired": (["tiredly", "wearily"], ["a tired person", "a weary man"]),
    "exhausted": (["in an exhausted way", "wearily"], ["an exhausted person", "an exhausted woman"]),
    "active": (["energetically", "vigorously"], ["an energetic person", "an active man"]),
    "musical": (["rhythmically", "theatrically"], ["a performer", "a musical actor"]),
    "giant": (["heavily like a giant", "with big heavy movements"], ["a giant", "a huge heavy man"]),
    "chimpira": (["like a thug", "with a swagger"], ["a thug", "a street punk"]),
}

SUBJECTS = ["a person", "someone", "a man", "a woman", "the person", "a human"]


def content_phrases(content: str) -> list:
    if content not in CONTENT_PHRASES:
        raise KeyError(f"no caption phrases for content label {content!r}")
    return CONTENT_PHRASES[content]


def _sentence(subject: str, verb: str, adverb: str = "") -> str:
    text = f"{subject} {verb}" + (f" {adverb}" if adverb else "")
    return text[0].upper() + text[1:] + "."


def clip_captions(content: str, style: str, rng: random.Random, count: int = 6) -> list:
    """Several distinct paraphrases for one labelled clip."""
    verbs = content_phrases(content)
    adverbs, styled_subjects = STYLE_PHRASES.get(style, ([""], []))
    out = []
    for _ in range(count * 4):
        verb = rng.choice(verbs)
        if styled_subjects and rng.random() < 0.4:
            cap = _sentence(rng.choice(styled_subjects), verb)
        else:
            cap = _sentence(rng.choice(SUBJECTS), verb, rng.choice(adverbs))
        if cap not in out:
            out.append(cap)
        if len(out) == count:
            break
    return out


def composition_captions(contents: list, style: str, rng: random.Random, count: int = 4) -> list:
    """Captions such as "A person walks forward, then waves the right hand."."""
    adverbs, _ = STYLE_PHRASES.get(style, ([""], []))
    out = []
    for _ in range(count * 4):
        verbs = [rng.choice(content_phrases(c)) for c in contents]
        if len(verbs) == 2:
            body = f"{verbs[0]}, then {verbs[1]}" if rng.random() < 0.6 else f"{verbs[0]} and then {verbs[1]}"
        else:
            body = f"{verbs[0]}, then {verbs[1]}, and then {verbs[2]}"
        adverb = rng.choice(adverbs)
        cap = _sentence(rng.choice(SUBJECTS), body, adverb)
        if cap not in out:
            out.append(cap)
        if len(out) == count:
            break
    return out


_SIDE = re.compile(r"\b(left|right)\b")


def swap_sides(text: str) -> str:
    return _SIDE.sub(lambda m: "right" if m.group(1) == "left" else "left", text)


def mirror_content(content: str) -> str:
    if "left" in content:
        return content.replace("left", "right")
    if "right" in content:
        return content.replace("right", "left")
    return content
