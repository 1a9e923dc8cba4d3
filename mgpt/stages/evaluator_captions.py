"""What the evaluator stage learns from every caption of a motion shard set, worked out when the set
is built instead of before every run's first batch.

Before its first batch the evaluator stage needs which motions have captions (only those can be
paired), a caption tagger fitted on the training captions that carry "lemma/POS" tokens (it tags
the captions that do not), and the vocabulary of the training captions' lemmas. Working these out
reads and decodes every sample of the training and validation splits and trains the tagger:
about 12 s for 10,000 motions on 2 cores, at every start. They depend on the shard set, the
training split and the seed only, so the shard builder (data_pipelines/build_motion_shards.py)
writes them beside the manifest:

    <set>/evaluator_captions.json  {"format", "seed", "train_split", "captioned": {split: [item, ...]},
                                    "tagger": "fitted" | "default" | "none",
                                    "untagged_train_captions": n, "vocabulary": [word, ...]}
    <set>/evaluator_tagger.json    the fitted CaptionTagger (when "tagger" is "fitted")

Items are positions in the split as a random-access view reads it (shards in manifest order).
Both files are listed in the manifest's "extras" with their size and SHA-256: opening the set
checks the size, reading a file checks its hash, `mgpt verify` checks both. The stage uses them
when they were made for its seed and training split (a tagger named in the config keeps the
stored vocabulary only when every training caption has tokens, so the tagger tags nothing);
otherwise, and for a set built without them, it works everything out as before and logs why.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mgpt.data.integrity import read_verified
from mgpt.data.loader import ShardSet
from mgpt.data.records import Caption
from mgpt.data.schema import decode_json
from mgpt.data.tario import iter_shard
from mgpt.evaluator.default_tagger import default_tagger
from mgpt.evaluator.pos_tagger import CaptionTagger, TaggerError
from mgpt.evaluator.words import END, START, UNKNOWN, WordVocabulary

CAPTIONS_FILE = "evaluator_captions.json"
TAGGER_FILE = "evaluator_tagger.json"
_FORMAT = "mgpt-evaluator-captions-1"

log = logging.getLogger(__name__)


def learned_vocabulary(token_lists: Iterable[list[str]]) -> WordVocabulary:
    """The markers plus every lemma of the given captions, most frequent first (ties by spelling)."""
    counts = Counter(
        token.rpartition("/")[0].lower() if "/" in token else token.lower()
        for tokens in token_lists
        for token in tokens
    )
    counts.pop("", None)
    markers = (START, END, UNKNOWN)
    words = [w for w, _ in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])) if w not in markers]
    return WordVocabulary(list(markers) + words)


def fit_tagger(captions: list[Caption], seed: int) -> tuple[CaptionTagger | None, str]:
    """The tagger for the captions without tokens and how it was made: fitted on those with
    tokens, the tagger shipped with mgpt when none has any, or none when every caption has them."""
    tagged = [(c.text, c.tokens) for c in captions if c.tokens]
    if not tagged:
        if all(c.tokens for c in captions):
            return None, "none"  # nothing to tag
        return default_tagger(), "default"
    tagger, _ = CaptionTagger.fit(tagged, seed=seed)
    return tagger, "fitted"


def caption_tokens(caption: Caption, tagger: CaptionTagger | None) -> list[str]:
    """A caption's own tokens, or the tagger's (fit_tagger gives a tagger whenever one lacks them)."""
    if caption.tokens or tagger is None:
        return list(caption.tokens)
    return tagger.tag(caption.text)


def write_evaluator_captions(
    root: Path, splits: dict[str, Any], seed: int = 0, train_split: str = "train"
) -> list[str]:
    """Work out the summary of the shards just written under `root` (the manifest's `splits`) and
    write its files there; returns their names (none when the set has no `train_split`)."""
    if train_split not in splits:
        return []
    captioned: dict[str, list[int]] = {}
    train_captions: list[Caption] = []
    for split, info in sorted(splits.items()):
        captioned[split] = []
        item = 0
        for entry in info["shards"]:
            for sample in iter_shard(str(root / entry["path"])):
                captions = [Caption.from_dict(d) for d in decode_json(sample["captions.json"])]
                if captions:
                    captioned[split].append(item)
                    if split == train_split:
                        train_captions.extend(captions)
                item += 1
    try:
        tagger, how = fit_tagger(train_captions, seed)
    except TaggerError as err:
        # Not the build's to refuse: the evaluator stage meets (and reports) it if it reads the set.
        log.warning(
            "%s not written: no caption tagger can be fitted on the %r captions (%s)", CAPTIONS_FILE, train_split, err
        )
        return []
    vocabulary = learned_vocabulary(caption_tokens(c, tagger) for c in train_captions)
    names = [CAPTIONS_FILE]
    if how == "fitted":
        tagger.save(root / TAGGER_FILE)
        names.append(TAGGER_FILE)
    summary = {
        "format": _FORMAT,
        "seed": seed,
        "train_split": train_split,
        "captioned": captioned,
        "tagger": how,
        "untagged_train_captions": sum(1 for c in train_captions if not c.tokens),
        "vocabulary": vocabulary.words,
    }
    (root / CAPTIONS_FILE).write_text(json.dumps(summary, separators=(",", ":")) + "\n", encoding="utf-8")
    return names


@dataclass
class StoredCaptions:
    captioned: dict[str, list[int]]  # split -> items with captions
    tagger: CaptionTagger | None
    vocabulary: WordVocabulary


class CaptionSummaryError(ValueError):
    """The shard set's evaluator caption summary is damaged or not one."""


def _checked_bytes(shard_set: ShardSet, name: str) -> bytes:
    return read_verified(shard_set.root / name, shard_set.manifest["extras"][name]["sha256"], CaptionSummaryError)


def _unusable(shard_set: ShardSet, why: str) -> None:
    log.info(
        "evaluator: %s of %s %s: reading every caption and fitting the caption tagger before the first batch",
        CAPTIONS_FILE,
        shard_set.root,
        why,
    )


def stored_captions(
    shard_set: ShardSet, seed: int, train_split: str, val_split: str, tagger_file: str | None
) -> StoredCaptions | None:
    """The build's summary when it fits these settings, else None (and a log line saying why)."""
    if shard_set.remote or CAPTIONS_FILE not in (shard_set.manifest.get("extras") or {}):
        _unusable(shard_set, "is absent (a set built before it was written, or read from a URL; rebuild to skip this)")
        return None
    summary = json.loads(_checked_bytes(shard_set, CAPTIONS_FILE))
    if not isinstance(summary, dict) or summary.get("format") != _FORMAT:
        raise CaptionSummaryError(f"{shard_set.root / CAPTIONS_FILE} is not an evaluator caption summary")
    if (summary["seed"], summary["train_split"]) != (seed, train_split):
        _unusable(
            shard_set,
            f"was made for seed {summary['seed']} and training split {summary['train_split']!r}, "
            f"this run uses seed {seed} and {train_split!r}",
        )
        return None
    if val_split not in summary["captioned"]:
        _unusable(shard_set, f"has no split {val_split!r}")
        return None
    if tagger_file is not None:
        if summary["untagged_train_captions"]:
            # The configured tagger tags those captions: the stored vocabulary may not be its own.
            _unusable(shard_set, f"was made with its own tagger, this run tags with {tagger_file}")
            return None
        tagger = CaptionTagger.load(tagger_file)
    elif summary["tagger"] == "fitted":
        tagger = CaptionTagger.loads(_checked_bytes(shard_set, TAGGER_FILE), str(shard_set.root / TAGGER_FILE))
    else:
        tagger = default_tagger() if summary["tagger"] == "default" else None
    return StoredCaptions(summary["captioned"], tagger, WordVocabulary(summary["vocabulary"]))
