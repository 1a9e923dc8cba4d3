"""When two instruction templates count as one: the near-duplicate rule of the template tests.

Two templates are near-duplicates when their inputs, brought to a canonical form, are at most one
word apart (one word substituted, inserted or deleted). The canonical form:

1. lower case; every placeholder becomes a token: {caption}, {motion}, a length ({frames} or
   {seconds}, so the unit does not make a phrasing new), a lower and an upper bound; unit words
   (frame(s), second(s)) become one unit token;
2. punctuation and quotes become spaces, whitespace collapses;
3. synonymous phrases ("no more than", "up to", "at most") and words ("make", "create",
   "generate", ...; "motion", "movement", "animation", ...) become one token per meaning, and
   filler words ("please", "just", ...) are dropped.

So templates that differ only in punctuation, case or spacing, or in one or more synonyms of the
table, or in one other word, count once. Pairs are found without comparing all of them: two token
sequences at most one edit apart share one of their "deletion keys" (the sequence itself, or the
sequence with one token removed).
"""

from __future__ import annotations

import re
from collections import defaultdict
from collections.abc import Iterable

PLACEHOLDER_TOKENS = [
    (r"\{caption\}", " ⟨caption⟩ "),
    (r"\{motion\}", " ⟨motion⟩ "),
    (r"\{min_(frames|seconds)\}", " ⟨min⟩ "),
    (r"\{max_(frames|seconds)\}", " ⟨max⟩ "),
    (r"\{(frames|seconds)\}", " ⟨n⟩ "),
]
FILLERS = {"please", "kindly", "just", "simply", "now", "here", "quickly", "also", "really", "so"}
# Multi-word phrases first (longest match wins), then single words.
PHRASES = {
    "atmost": [
        "at most",
        "no more than",
        "not more than",
        "up to",
        "no longer than",
        "not longer than",
        "at the most",
        "a maximum of",
        "under",
    ],
    "atleast": [
        "at least",
        "no fewer than",
        "no less than",
        "not less than",
        "a minimum of",
        "no shorter than",
        "at the least",
    ],
    "range": ["anywhere from", "anywhere between", "somewhere between", "between", "from"],
    "iwant": [
        "i would like",
        "i d like",
        "i want",
        "i need",
        "i wish",
        "i would love",
        "i d love",
        "i am after",
        "i m after",
        "i am looking for",
        "i m looking for",
        "give me",
        "show me",
        "let me see",
    ],
    "can": ["can you", "could you", "would you", "will you", "are you able to"],
    "how long": ["how long", "how many", "what length", "what duration", "how much time"],
    "unit": ["frames", "frame", "seconds", "second", "secs", "sec", "time steps"],
}
WORDS = {
    "make": [
        "make",
        "create",
        "generate",
        "produce",
        "synthesize",
        "synthesise",
        "build",
        "render",
        "craft",
        "compose",
        "construct",
        "output",
        "return",
        "provide",
        "give",
        "show",
        "animate",
        "depict",
        "demonstrate",
        "perform",
        "display",
        "present",
        "design",
        "invent",
        "improvise",
        "write",
        "realize",
        "realise",
        "visualize",
        "visualise",
        "express",
        "illustrate",
        "portray",
        "deliver",
        "play",
        "act",
        "model",
        "simulate",
        "produce",
        "draft",
        "sketch",
        "devise",
        "dream",
        "come",
        "choreograph",
        "stage",
        "enact",
        "dramatize",
        "dramatise",
        "reproduce",
        "recreate",
        "put",
        "turn",
        "convert",
        "translate",
        "map",
    ],
    "motion": [
        "motion",
        "motions",
        "movement",
        "movements",
        "move",
        "moves",
        "animation",
        "animations",
        "clip",
        "clips",
        "sequence",
        "sequences",
        "action",
        "actions",
        "activity",
        "activities",
        "performance",
        "gesture",
        "gestures",
        "take",
        "recording",
        "mocap",
        "poses",
        "footage",
        "shot",
        "piece",
    ],
    "person": [
        "person",
        "human",
        "humans",
        "people",
        "character",
        "figure",
        "someone",
        "somebody",
        "actor",
        "avatar",
        "man",
        "woman",
        "individual",
        "performer",
        "mover",
        "body",
        "skeleton",
        "puppet",
        "agent",
        "subject",
        "they",
        "he",
        "she",
    ],
    "describe": [
        "describe",
        "caption",
        "captions",
        "summarize",
        "summarise",
        "explain",
        "narrate",
        "tell",
        "say",
        "report",
        "label",
        "state",
        "write",
        "characterize",
        "recount",
        "name",
        "identify",
        "sum",
    ],
    "text": [
        "text",
        "description",
        "caption",
        "prompt",
        "sentence",
        "words",
        "phrase",
        "line",
        "script",
        "instruction",
        "instructions",
        "request",
        "wording",
        "quote",
        "statement",
        "note",
    ],
    "last": [
        "last",
        "lasts",
        "lasting",
        "run",
        "runs",
        "running",
        "take",
        "takes",
        "taking",
        "span",
        "spans",
        "spanning",
        "cover",
        "covers",
        "covering",
        "go",
        "goes",
        "continue",
        "continues",
        "continuing",
        "long",
        "length",
        "duration",
        "lengths",
        "durations",
        "longer",
    ],
    "a": ["a", "an", "the", "this", "these", "that", "those", "its", "my", "your", "some", "one", "any"],
    "given": ["following", "given", "provided", "below", "above", "next", "supplied", "attached", "shown"],
    "that": ["which", "who", "where", "whose"],
    "me": ["me", "us"],
    "want": ["want", "like", "need", "wish", "love", "prefer", "require"],
    "finish": [
        "finish",
        "complete",
        "continue",
        "extend",
        "carry",
        "resume",
        "proceed",
        "predict",
        "forecast",
        "prolong",
        "follow",
    ],
    "fill": [
        "fill",
        "infill",
        "inpaint",
        "bridge",
        "patch",
        "restore",
        "repair",
        "reconstruct",
        "recover",
        "supply",
        "complete",
    ],
    "missing": [
        "missing",
        "masked",
        "hidden",
        "absent",
        "lost",
        "gap",
        "gaps",
        "hole",
        "holes",
        "blank",
        "blanks",
        "covered",
        "removed",
        "erased",
        "cut",
    ],
    "middle": ["middle", "center", "centre", "inside", "interior", "between"],
    "exactly": ["exactly", "precisely", "exact", "precise"],
    "random": ["random", "arbitrary", "any", "whatever", "anything", "something", "unspecified"],
    "short": ["short", "brief", "quick", "little", "small"],
    "estimate": [
        "estimate",
        "guess",
        "predict",
        "judge",
        "gauge",
        "figure",
        "work",
        "reckon",
        "tell",
        "calculate",
        "compute",
        "count",
        "measure",
        "determine",
    ],
}


def _table() -> tuple[list[tuple[tuple[str, ...], str]], dict[str, str]]:
    phrases = sorted(((tuple(p.split()), key) for key, ps in PHRASES.items() for p in ps), key=lambda x: -len(x[0]))
    words = {}
    for key, ws in WORDS.items():
        for w in ws:
            words.setdefault(w, key)
    return phrases, words


_PHRASES, _WORDS = _table()


def canonical(text: str) -> tuple[str, ...]:
    """The canonical token sequence of a template input (see the module docstring)."""
    t = text.lower()
    for pattern, token in PLACEHOLDER_TOKENS:
        t = re.sub(pattern, token, t)
    t = re.sub(r"[^a-z0-9⟨⟩\s]", " ", t)
    raw = [w for w in t.split() if w not in FILLERS]
    out: list[str] = []
    i = 0
    while i < len(raw):
        for phrase, key in _PHRASES:
            if tuple(raw[i : i + len(phrase)]) == phrase:
                out.append(key)
                i += len(phrase)
                break
        else:
            out.append(_WORDS.get(raw[i], raw[i]))
            i += 1
    # A run of one token ("motion sequence" -> motion motion) reads as one.
    return tuple(w for j, w in enumerate(out) if j == 0 or w != out[j - 1])


def _keys(tokens: tuple[str, ...]) -> Iterable[tuple[str, ...]]:
    yield tokens
    for i in range(len(tokens)):
        yield tokens[:i] + ("\0",) + tokens[i + 1 :]  # substitution at i
        yield tokens[:i] + tokens[i + 1 :]  # deletion of i (matches an insertion in the other)


def near_duplicates(texts: list[str]) -> list[tuple[int, int]]:
    """Index pairs (i < j) of texts at most one canonical word apart."""
    forms = [canonical(t) for t in texts]
    buckets: dict[tuple[str, ...], set[int]] = defaultdict(set)
    for i, form in enumerate(forms):
        for key in _keys(form):
            buckets[key].add(i)
    pairs = set()
    for members in buckets.values():
        if len(members) > 1:
            ordered = sorted(members)
            pairs.update(
                (a, b) for n, a in enumerate(ordered) for b in ordered[n + 1 :] if _within_one(forms[a], forms[b])
            )
    return sorted(pairs)


def _within_one(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if abs(len(a) - len(b)) > 1:
        return False
    if len(a) == len(b):
        return sum(x != y for x, y in zip(a, b)) <= 1
    short, long = (a, b) if len(a) < len(b) else (b, a)
    return any(long[:i] + long[i + 1 :] == short for i in range(len(long)))
