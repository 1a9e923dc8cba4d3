"""A tiny tagged-phrase language for the caption grammar.

Templates are written as space-separated `word/POS` items; `word/POS=lemma` gives the lemma of
an inflected noun or verb. Slots in braces are filled at realisation time:
`{poss}` possessive determiner, `{side}` / `{other}` the side words, `{n}` a number word, and any
other `{verb}` is that verb inflected to the clause's form ("3s": walks, "ing": walking).

Tokens follow the HumanML3D files: punctuation is dropped, nouns and verbs are lemmatised
(except the word "left"), other words are kept as written, tags are Universal POS tags.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

UPOS = frozenset(
    [
        "ADJ",
        "ADP",
        "ADV",
        "AUX",
        "CCONJ",
        "DET",
        "INTJ",
        "NOUN",
        "NUM",
        "PART",
        "PRON",
        "PROPN",
        "PUNCT",
        "SCONJ",
        "SYM",
        "VERB",
        "X",
    ]
)
NUMBER_WORDS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")

# Verbs whose final consonant doubles before -ing; other spellings follow the regular rules.
_DOUBLING = frozenset({"run", "step", "squat", "sit", "hop", "clap", "jog", "jab", "get", "put", "skip", "stop"})
_ES_ENDINGS = ("ch", "sh", "s", "x", "z", "o")


class GrammarError(ValueError):
    """A template is malformed (unknown tag, empty word, unfilled slot)."""


@dataclass(frozen=True)
class Token:
    text: str  # as written in the caption
    pos: str  # Universal POS tag
    lemma: str  # the word used in the "word/POS" token list

    def tagged(self) -> str:
        return f"{self.lemma}/{self.pos}"


def inflect(verb: str, form: str) -> str:
    """'3s' -> third person singular, 'ing' -> present participle, 'base' -> unchanged."""
    if form == "base":
        return verb
    if form == "3s":
        if verb in ("do", "go"):
            return verb + "es"
        if verb.endswith(_ES_ENDINGS):
            return verb + "es"
        if verb.endswith("y") and verb[-2] not in "aeiou":
            return verb[:-1] + "ies"
        return verb + "s"
    if form == "ing":
        if verb in _DOUBLING:
            return verb + verb[-1] + "ing"
        if verb.endswith("e") and not verb.endswith(("ee", "ye")):
            return verb[:-1] + "ing"
        return verb + "ing"
    raise GrammarError(f"unknown verb form {form!r}")


def _token(item: str) -> Token:
    word, sep, tag = item.rpartition("/")
    if not sep or not word:
        raise GrammarError(f"template item {item!r} is not word/POS")
    tag, _, lemma = tag.partition("=")
    if tag not in UPOS:
        raise GrammarError(f"unknown POS tag {tag!r} in {item!r}")
    if tag in ("NOUN", "VERB") and word != "left":
        return Token(word, tag, lemma or word)
    return Token(word, tag, word)


_SLOT = re.compile(r"\{(\w+)\}")


def realise(template: str, form: str, slots: dict[str, str]) -> list[Token]:
    """Tokens of one template: fixed slots substituted, `{verb}` slots inflected to `form`."""

    def fill(m: re.Match[str]) -> str:
        name = m.group(1)
        if name in slots:
            return slots[name]
        return f"{inflect(name, form)}/VERB={name}"

    text = _SLOT.sub(fill, template)
    if "{" in text or "}" in text:
        raise GrammarError(f"unfilled slot in {template!r}")
    return [_token(item) for item in text.split()]


def number_word(n: int) -> str:
    if not 0 <= n < len(NUMBER_WORDS):
        raise GrammarError(f"no number word for {n}")
    return NUMBER_WORDS[n]


def times_phrase(n: int) -> str:
    """Tagged phrase for a repetition count: once, twice, three times..."""
    if n == 1:
        return "once/ADV"
    if n == 2:
        return "twice/ADV"
    return f"{number_word(n)}/NUM times/NOUN=time"


def caption_line(tokens: list[Token], punct: str) -> tuple[str, list[str]]:
    """(caption text, "lemma/POS" list); a comma before a token is written as ", " in the text."""
    words = []
    for tok in tokens:
        if tok.pos == "PUNCT":
            if words:
                words[-1] += tok.text
            continue
        words.append(tok.text)
    tags = [t.tagged() for t in tokens if t.pos != "PUNCT"]
    return " ".join(words) + punct, tags
