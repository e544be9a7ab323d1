"""The words of a prompt as the engine lists them (engine.tokenize(prompt)["words"]: dicts with
"text", "char_begin"/"char_end", "token_begin"/"token_end"): punctuation, action phrases.

Pure Python (no compiled module): the add-on's panel reads it while drawing.
"""

# Words that end an action's phrase: "raises both hands and then walks" holds two actions.
PHRASE_BREAKS = frozenset({"and", "then", "while", "before", "after", "but", "or", "as", "until", "when", ",", ".",
                           ";", ":", "!", "?"})  # fmt: skip

# Words that name no action, skipped by the per-verb count (a short list: there is no tagger).
NOT_ACTIONS = frozenset({
    "a", "an", "the", "person", "man", "woman", "someone", "he", "she", "his", "her", "their", "and", "then",
    "with", "to", "of", "in", "on", "at", "while", "forward", "forwards", "backward", "backwards", "right", "left",
    "hand", "hands", "arm", "arms", "leg", "legs", "foot", "feet", "head", "slowly", "quickly", "up", "down",
    "around", "times", "twice", "once", "body", "it", "is",
})  # fmt: skip


def is_word(text):
    """False for the punctuation the engine lists as words of their own (",", "."): no letter or digit."""
    return any(ch.isalnum() for ch in text)


def may_be_action(text):
    """Whether a word may name an action (a verb): letters only and not in NOT_ACTIONS."""
    return text.isalpha() and text.lower() not in NOT_ACTIONS


def first_word(words):
    """Index of the first word that is not punctuation (0 when there is none)."""
    return next((i for i, w in enumerate(words) if is_word(w["text"])), 0)


def phrase_span(words, index):
    """[index, end): the word and the words after it up to the next phrase break or the end.

    Erasing and grounding hide their words from the rest of the prompt (docs/editing.md); on the
    default model "both hands" alone still means raising them, so erasing or grounding only
    "raises" would leave the hands up. The panel therefore acts on the verb's whole phrase."""
    end = index + 1
    while end < len(words) and words[end]["text"].lower() not in PHRASE_BREAKS:
        end += 1
    return index, end
