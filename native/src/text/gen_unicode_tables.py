"""Generates unicode_tables.inc, the character tables of the native BERT basic tokenizer.

Run from the repository root:  python native/src/text/gen_unicode_tables.py
The output is committed; this script is only needed when the tables must change.

Why the tables are probed and not only read from `unicodedata`: the text encoder was trained
(and our PyTorch reference runs) with the transformers BertTokenizer, which is backed by the
HF `tokenizers` library. That library mixes Unicode versions: its category tables
(punctuation, "other", non-spacing marks) and its NFD data predate Unicode 14, while its
lower-casing follows a newer Unicode. For token ids to be identical on every input, the
native tables must reproduce that behaviour, not today's Unicode. So the base comes from
Python's unicodedata and every code point is then checked against the reference normaliser
and pre-tokeniser; where they differ, the reference wins. The script verifies at the end
that the emitted tables reproduce the reference for every code point.

Runtime model (native/src/text/unicode.cpp applies it per code point of the input):
  1. \\t \\n \\r -> space.
  2. class DELETE -> removed (NUL, U+FFFD, control/format/private-use, and marks that
     "strip accents" removes after NFD when the mark stands alone).
  3. White_Space -> space (a fixed list in the C++ code).
  4. CJK ideographs (fixed ranges in the C++ code) -> their own word.
  5. otherwise the fold table (NFD, drop non-spacing marks, lower-case); Hangul syllables
     are decomposed algorithmically and are not in the table.
  The pre-tokeniser then splits on spaces and isolates every code point of class PUNCT.
"""

import pathlib
import sys
import unicodedata as ud

DELETE, PUNCT = 1, 2
HANGUL_FIRST, HANGUL_LAST = 0xAC00, 0xD7A3
WHITESPACE = {
    0x9,
    0xA,
    0xB,
    0xC,
    0xD,
    0x20,
    0x85,
    0xA0,
    0x1680,
    *range(0x2000, 0x200B),
    0x2028,
    0x2029,
    0x202F,
    0x205F,
    0x3000,
}
ASCII_PUNCT = set(b"!\"#$%&'()*+,-./:;<=>?@[\\]^_`{|}~")


def is_cjk(c: int) -> bool:
    # Same ranges as the C++ code, including the reference's 0x2B920 lower bound.
    return (
        0x4E00 <= c <= 0x9FFF
        or 0x3400 <= c <= 0x4DBF
        or 0x20000 <= c <= 0x2A6DF
        or 0x2A700 <= c <= 0x2B73F
        or 0x2B740 <= c <= 0x2B81F
        or 0x2B920 <= c <= 0x2CEAF
        or 0xF900 <= c <= 0xFAFF
        or 0x2F800 <= c <= 0x2FA1F
    )


def hangul_nfd(c: int) -> str:
    s = c - HANGUL_FIRST
    lead, vowel, trail = 0x1100 + s // 588, 0x1161 + (s % 588) // 28, 0x11A7 + s % 28
    return chr(lead) + chr(vowel) + (chr(trail) if trail != 0x11A7 else "")


def base_tables():
    """Class and fold per code point from Python's unicodedata alone."""
    cls, fold = {}, {}
    for c in range(0x110000):
        if 0xD800 <= c <= 0xDFFF:
            continue
        ch = chr(c)
        cat = ud.category(ch)
        if c in (0, 0xFFFD) or cat in ("Cc", "Cf", "Co", "Cs"):
            if c not in (9, 10, 13):
                cls[c] = DELETE
                continue
        if c in ASCII_PUNCT or cat.startswith("P"):
            cls[c] = PUNCT
        if HANGUL_FIRST <= c <= HANGUL_LAST:
            continue
        stripped = "".join(x for x in ud.normalize("NFD", ch) if ud.category(x) != "Mn")
        folded = "".join(x.lower() for x in stripped)
        if folded == "":
            cls[c] = DELETE
        elif folded != ch:
            fold[c] = folded
    return cls, fold


def emulate(c: int, cls, fold) -> str:
    """What the native normaliser makes of a lone code point (mirror of unicode.cpp)."""
    if c in (9, 10, 13):
        return " "
    if cls.get(c) == DELETE:
        return ""
    if c in WHITESPACE:
        return " "
    if HANGUL_FIRST <= c <= HANGUL_LAST:
        out = hangul_nfd(c)
    else:
        out = fold.get(c, chr(c))
    return f" {out} " if is_cjk(c) else out


def reference():
    try:
        sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[3]))
        from training.model.text_encoders import load_reference_tokenizer

        tok = load_reference_tokenizer()
    except Exception as exc:  # noqa: BLE001 - any failure means "no reference here"
        print(
            f"warning: reference tokenizer unavailable ({exc}); tables follow Unicode {ud.unidata_version} only",
            file=sys.stderr,
        )
        return None
    return tok.backend_tokenizer.normalizer, tok.backend_tokenizer.pre_tokenizer


def main() -> int:
    cls, fold = base_tables()
    ref = reference()
    fixed = 0
    if ref is not None:
        norm, pre = ref
        for c in range(0x110000):
            if 0xD800 <= c <= 0xDFFF:
                continue
            ch = chr(c)
            want = norm.normalize_str(ch)
            if emulate(c, cls, fold) != want:
                fixed += 1
                if want == "":
                    cls[c] = DELETE
                    fold.pop(c, None)
                else:
                    if cls.get(c) == DELETE:
                        del cls[c]
                    core = want.strip(" ") if is_cjk(c) else want
                    if core == ch:
                        fold.pop(c, None)
                    else:
                        fold[c] = core
            if cls.get(c) != DELETE:
                pieces = [w for w, _ in pre.pre_tokenize_str("a" + ch + "b")]
                ref_punct = pieces == ["a", ch, "b"]
                if ref_punct != (cls.get(c) == PUNCT):
                    fixed += 1
                    if ref_punct:
                        cls[c] = PUNCT
                    else:
                        cls.pop(c, None)
            elif cls.get(c) == PUNCT:
                del cls[c]
        for c in range(0x110000):
            if 0xD800 <= c <= 0xDFFF:
                continue
            assert emulate(c, cls, fold) == norm.normalize_str(chr(c)), hex(c)

    runs = []
    prev = None
    for c in range(0x110000):
        v = cls.get(c, 0)
        if v != prev:
            runs.append((c, v))
            prev = v
    fold1 = sorted((c, ord(f)) for c, f in fold.items() if len(f) == 1)
    foldn = sorted((c, f) for c, f in fold.items() if len(f) > 1)
    assert all(len(f) <= 3 for _, f in foldn)

    src = f"Unicode {ud.unidata_version}"
    if ref is not None:
        src += f", adjusted to the reference tokenizer at {fixed} code points"
    out = [
        "// Generated by native/src/text/gen_unicode_tables.py; do not edit by hand.",
        f"// Source: Python unicodedata, {src}.",
        "// Included only by unicode.cpp. See the generator's docstring for the model.",
        "",
        f"static const uint32_t kClassRunStart[{len(runs)}] = {{",
    ]

    def rows(items, per):
        for i in range(0, len(items), per):
            out.append("    " + " ".join(items[i : i + per]))

    rows([f"0x{c:X}," for c, _ in runs], 10)
    out += ["};", f"static const uint8_t kClassRunValue[{len(runs)}] = {{"]
    rows([f"{v}," for _, v in runs], 32)
    out += ["};", f"static const uint32_t kFold1[{len(fold1)}][2] = {{"]
    rows([f"{{0x{c:X}, 0x{f:X}}}," for c, f in fold1], 6)
    out += ["};", f"static const uint32_t kFoldN[{len(foldn)}][4] = {{"]
    rows(
        ["{" + ", ".join(f"0x{x:X}" for x in [c] + [ord(y) for y in f] + [0] * (3 - len(f))) + "}," for c, f in foldn],
        3,
    )
    out += ["};", ""]
    path = pathlib.Path(__file__).with_name("unicode_tables.inc")
    path.write_text("\n".join(out))
    print(f"{path}: {len(runs)} class runs, {len(fold1)} + {len(foldn)} fold entries, {fixed} reference adjustments")
    return 0


if __name__ == "__main__":
    sys.exit(main())
