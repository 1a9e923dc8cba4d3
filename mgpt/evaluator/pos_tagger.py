"""Part-of-speech tags and lemmas for generated captions, offline (motion-to-text R-Precision).

The evaluator reads captions as HumanML3D tokens "word/POS": universal POS tags, with nouns and
verbs lemmatised (except "left", which would become "leave"). HumanML3D made these with spaCy's
`en_core_web_sm`, which is not on PyPI; NLTK's pretrained tagger and WordNet lemmatiser need data
downloads; stanza and flair download models at run time.

Choice: NLTK's averaged-perceptron tagger (`nltk.tag.perceptron.PerceptronTagger`, pure Python,
well kept) trained here, offline, on the dataset's own tagged captions. Each caption file line
holds the raw caption and its spaCy tokens; the caption's words are aligned one to one with the
tokens (lines whose counts differ are skipped and counted), which gives (surface word, tag)
sentences for the tagger and a surface -> lemma lexicon. Being trained on the same tagger's
output over the same domain, it reproduces the dataset's tags far better than a general tagger
with a different tag set would. Words never seen in training get a lemma from suffix rules
(-s, -es, -ies, -ing, -ed, doubled consonants) checked against the lemmas seen in training.

The fitted tagger is saved as JSON (no pickle) with `save` / `load`.
"""

from __future__ import annotations

import json
import random
import re
from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from nltk.tag.perceptron import AveragedPerceptron, PerceptronTagger

_WORD = re.compile(r"[a-z]+(?:'[a-z]+)*")
_LEMMATISED = ("NOUN", "VERB")
_KEEP_AS_IS = frozenset({"left"})  # "left" as a direction, never the past of "leave"
_FORMAT = "mgpt-caption-tagger-1"


class TaggerError(ValueError):
    """The tagger was used before fitting, or its file is missing or malformed."""


def surface_words(text: str) -> list[str]:
    """Lower-cased alphabetic words of a caption, split the way the dataset's tokens were.

    Hyphens join words ("t-pose" -> "tpose"); clitics are dropped ("person's" -> "person",
    "don't" -> "do"); numbers and punctuation are not words.
    """
    words = []
    for token in _WORD.findall(text.replace("-", "").lower()):
        if "'" in token:
            token = token[:-3] if token.endswith("n't") else token.split("'", 1)[0]
        if token:
            words.append(token)
    return words


def _lemma_candidates(word: str, pos: str) -> list[str]:
    """Possible lemmas of an inflected noun/verb form, most specific rule first."""
    out = []
    if word.endswith("ies") and len(word) > 4:
        out.append(word[:-3] + "y")
    if word.endswith("es") and len(word) > 3:
        out.append(word[:-2])
    if word.endswith("s") and not word.endswith("ss") and len(word) > 2:
        out.append(word[:-1])
    if pos == "VERB":
        for suffix in ("ing", "ed"):
            if word.endswith(suffix) and len(word) > len(suffix) + 2:
                stem = word[: -len(suffix)]
                out.append(stem)
                out.append(stem + "e")
                if len(stem) > 2 and stem[-1] == stem[-2]:
                    out.append(stem[:-1])
    return out


@dataclass
class FitReport:
    aligned: int = 0
    skipped: int = 0


@dataclass
class CaptionTagger:
    """Tags captions into "lemma/POS" tokens; fit it on tagged captions first."""

    lemmas: dict[str, dict[str, str]] = field(default_factory=dict)  # pos -> surface -> lemma
    known_lemmas: set[str] = field(default_factory=set)
    _tagger: PerceptronTagger | None = None

    @classmethod
    def fit(
        cls, captions: Iterable[tuple[str, list[str]]], iterations: int = 5, seed: int = 0
    ) -> tuple[CaptionTagger, FitReport]:
        """Train on (caption text, ["lemma/POS", ...]) pairs, e.g. every line of HumanML3D texts/."""
        report = FitReport()
        sentences: list[list[tuple[str, str]]] = []
        lemma_counts: dict[tuple[str, str], Counter[str]] = defaultdict(Counter)
        for text, tokens in captions:
            words = surface_words(text)
            pairs = [t.rpartition("/") for t in tokens]
            if not words or len(words) != len(pairs) or any(not sep for _, sep, _ in pairs):
                report.skipped += 1
                continue
            report.aligned += 1
            sentences.append([(w, tag) for w, (_, _, tag) in zip(words, pairs)])
            for w, (lemma, _, tag) in zip(words, pairs):
                if tag in _LEMMATISED:
                    lemma_counts[(tag, w)][lemma.lower()] += 1
        if not sentences:
            raise TaggerError(f"no caption could be aligned with its tokens ({report.skipped} skipped)")
        tagger = PerceptronTagger(load=False)
        # nltk shuffles with the global `random`; seed it for a reproducible tagger, then restore.
        state = random.getstate()
        random.seed(seed)
        try:
            tagger.train(sentences, nr_iter=iterations)
        finally:
            random.setstate(state)
        lemmas: dict[str, dict[str, str]] = defaultdict(dict)
        for (tag, word), counts in lemma_counts.items():
            lemmas[tag][word] = counts.most_common(1)[0][0]
        known = {lemma for by_word in lemmas.values() for lemma in by_word.values()}
        return cls(dict(lemmas), known, tagger), report

    @classmethod
    def from_caption_files(cls, texts_dir: str | Path, **fit_args: object) -> tuple[CaptionTagger, FitReport]:
        """Fit on every line "caption#tokens#start#end" of the `*.txt` files of a HumanML3D texts/ folder."""
        files = sorted(Path(texts_dir).glob("*.txt"))
        if not files:
            raise TaggerError(f"no caption files (*.txt) in {texts_dir}")

        def lines() -> Iterable[tuple[str, list[str]]]:
            for path in files:
                for line in path.read_text(encoding="utf-8").splitlines():
                    parts = line.split("#")
                    if len(parts) >= 2 and parts[1].strip():
                        yield parts[0], parts[1].split()

        return cls.fit(lines(), **fit_args)  # type: ignore[arg-type]

    def lemma(self, word: str, pos: str) -> str:
        if pos not in _LEMMATISED or word in _KEEP_AS_IS:
            return word
        seen = self.lemmas.get(pos, {}).get(word)
        if seen is not None:
            return seen
        if word in self.known_lemmas:
            return word
        return next((c for c in _lemma_candidates(word, pos) if c in self.known_lemmas), word)

    def tag(self, text: str) -> list[str]:
        """ "lemma/POS" tokens of a caption, in the dataset's convention."""
        if self._tagger is None:
            raise TaggerError("the caption tagger is not fitted: use CaptionTagger.fit, from_caption_files or load")
        words = surface_words(text)
        if not words:
            return []
        return [f"{self.lemma(w, pos)}/{pos}" for w, pos in self._tagger.tag(words)]

    def save(self, path: str | Path) -> None:
        if self._tagger is None:
            raise TaggerError("nothing to save: the caption tagger is not fitted")
        payload = {
            "format": _FORMAT,
            "weights": self._tagger.model.weights,
            "tagdict": self._tagger.tagdict,
            "classes": sorted(self._tagger.classes),
            "lemmas": self.lemmas,
            "known_lemmas": sorted(self.known_lemmas),
        }
        Path(path).write_text(json.dumps(payload), encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> CaptionTagger:
        path = Path(path)
        if not path.is_file():
            raise TaggerError(
                f"caption tagger file {path} does not exist (fit one with CaptionTagger.from_caption_files)"
            )
        return cls.loads(path.read_bytes(), str(path))

    @classmethod
    def loads(cls, data: bytes, where: str = "caption tagger") -> CaptionTagger:
        """A tagger from the bytes `save` writes (`where` names them in errors)."""
        try:
            payload = json.loads(data)
            if payload.get("format") != _FORMAT:
                raise TaggerError(f"{where} is not a caption tagger file (format {payload.get('format')!r})")
            tagger = PerceptronTagger(load=False)
            tagger.model = AveragedPerceptron(payload["weights"])
            tagger.model.classes = set(payload["classes"])
            tagger.classes = set(payload["classes"])
            tagger.tagdict = dict(payload["tagdict"])
            return cls(dict(payload["lemmas"]), set(payload["known_lemmas"]), tagger)
        except (KeyError, TypeError, AttributeError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise TaggerError(f"{where} is a malformed caption tagger file: {err}") from err
