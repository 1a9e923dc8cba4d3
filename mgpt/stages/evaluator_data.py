"""Data of the evaluator stage: whole captioned motions with one caption each, as evaluator batches.

Every motion of a split comes whole (a timed caption crops it to its sub-clip; longer than
`data.max_frames` -> a crop of that many frames), normalised with the shard set's statistics, with
one of its captions picked by draws keyed by (seed, epoch, index) (KeyedDraws), so a resumed run, any
worker count and any world size see the same pairs. Validation picks with epoch 0, so every
validation pass sees the same pairs.

Captions reach the evaluator as "lemma/POS" tokens: the shard's own tokens (HumanML3D carries
them) or, for captions without tokens, those of a `CaptionTagger` (`model.evaluator.tagger`, or
one fitted here on the training captions that have tokens, or, when none has, the tagger shipped
with mgpt, mgpt/evaluator/default_tagger.py). Word vectors come from a file
(`model.evaluator.word_vectors`: a folder like glove_vocab/ or an .npy next to
`model.evaluator.word_list`) or are learned over the lemmas of the training captions.
Motions without any caption cannot be paired and are left out (and counted).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch.utils.data import Dataset

from mgpt.data.config import DataConfig
from mgpt.data.datamodule import StageDataModule, resolve_path
from mgpt.data.loader import ShardSet
from mgpt.data.motion_batch import ExampleSpec, KeyedDraws, collate_examples, float32_stats, make_example
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.records import Caption
from mgpt.data.sampler import split_key
from mgpt.data.schema import decode_motion_sample
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.pos_tagger import CaptionTagger
from mgpt.evaluator.words import WordFileError, WordVocabulary, encode_caption, pad_encoded
from mgpt.stages.evaluator_captions import (
    StoredCaptions,
    caption_tokens,
    fit_tagger,
    learned_vocabulary,
    stored_captions,
)

WORD_FILES = ("our_vab_words.pkl", "our_vab_idx.pkl")
_KEPT_CAPTIONS = 500_000  # more than HumanML3D's training captions with their mirrors


class EvaluatorDataError(ValueError):
    """The shard set or the word files cannot feed the evaluator stage."""


def vocabulary_from_files(cfg: EvaluatorConfig) -> WordVocabulary | None:
    """Frozen word vectors named by the config, or None when they are to be learned.

    `word_vectors` may be a folder holding a word list (our_vab_words.pkl or our_vab_idx.pkl) and
    exactly one .npy of vectors, or an .npy file with `word_list` naming the pickled words.
    """
    if cfg.word_vectors is None:
        if cfg.word_list is not None:
            return WordVocabulary.from_files(cfg.word_list)
        return None
    path = Path(cfg.word_vectors)
    if path.is_dir():
        words = next((path / n for n in WORD_FILES if (path / n).is_file()), None)
        arrays = sorted(path.glob("*.npy"))
        if words is None or len(arrays) != 1:
            raise WordFileError(
                f"word-vector folder {path} needs one of {', '.join(WORD_FILES)} and exactly one "
                f".npy of vectors (found {[a.name for a in arrays]})"
            )
        return WordVocabulary.from_files(words, arrays[0])
    if cfg.word_list is None:
        raise WordFileError(
            f"model.evaluator.word_vectors={path} is a file: also set model.evaluator.word_list "
            "(the pickled word list of its rows), or point word_vectors at the folder"
        )
    return WordVocabulary.from_files(cfg.word_list, path)


@dataclass
class CaptionEncoder:
    """Caption text + tokens -> the evaluator's word ids / POS one-hots (tags untokenised captions)."""

    vocab: WordVocabulary
    tagger: CaptionTagger | None
    max_words: int

    def tokens(self, text: str, tokens: list[str]) -> list[str]:
        if tokens:
            return list(tokens)
        if self.tagger is None:
            raise EvaluatorDataError(f"caption {text!r} has no word/POS tokens and no caption tagger is available")
        return self.tagger.tag(text)

    def __post_init__(self) -> None:
        # A training split's captions are a fixed set met again every epoch: each one's word ids
        # and POS classes are kept once worked out (up to _KEPT_CAPTIONS of them, about 0.3 KB
        # each), so later epochs look them up instead of encoding (or tagging) them again.
        self._kept: dict[tuple[str, tuple[str, ...]], tuple[list[int], list[int]]] = {}

    def encoded(self, text: str, tokens: list[str]) -> tuple[list[int], list[int]]:
        key = (text, tuple(tokens))
        found = self._kept.get(key)
        if found is None:
            found = encode_caption(self.tokens(text, tokens), self.vocab, self.max_words)
            if len(self._kept) < _KEPT_CAPTIONS:
                self._kept[key] = found
        return found

    def __call__(self, texts: list[str], token_lists: list[list[str]]) -> dict[str, torch.Tensor]:
        encoded = pad_encoded([self.encoded(t, k) for t, k in zip(texts, token_lists)], self.vocab, self.max_words)
        return {"word_ids": encoded.word_ids, "pos_onehot": encoded.pos_onehot, "text_lengths": encoded.lengths}


class PairDataset(Dataset):
    """Captioned motions of one split; keys are `(index, epoch)` or a bare index (epoch 0)."""

    def __init__(self, shards: ShardIndexDataset, items: list[int], spec: ExampleSpec, seed: int) -> None:
        self.shards, self.items, self.spec, self.seed = shards, items, spec, seed

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, key: Any) -> dict[str, Any]:
        index, epoch = split_key(key)
        sample = self.shards.motion_sample(self.items[index])
        example = make_example(sample, self.spec, KeyedDraws(self.seed, epoch, index))
        example["index"] = index
        return example


@dataclass
class PairCollate:
    """Pads and normalises motions (collate_examples) and encodes their captions."""

    stats: tuple[np.ndarray, np.ndarray]
    captions: CaptionEncoder

    def __call__(self, examples: list[dict[str, Any]]) -> dict[str, Any]:
        batch = collate_examples(examples, stats=self.stats)
        out = {
            "motion": batch["features"],
            "motion_lengths": batch["lengths"],
            "ids": batch["ids"],
            "captions": batch["captions"],
            "index": torch.tensor([e["index"] for e in examples]),
        }
        out.update(self.captions(batch["captions"], batch["tokens"]))
        return out


def _captioned(shards: ShardIndexDataset) -> tuple[list[int], list[Caption]]:
    """Indices of the motions that have captions, and all their captions (one ranged read each)."""
    items, captions = [], []
    for i in range(len(shards)):
        sample = decode_motion_sample(shards.raw(i))
        if sample.captions:
            items.append(i)
            captions.extend(sample.captions)
    return items, captions


class EvaluatorData:
    """What the evaluator stage trains on: the captioned motions of the train and val splits, the
    word vocabulary and tagger their captions are encoded with, and the DataModule over them."""

    def __init__(self, data: DataConfig, evaluator: EvaluatorConfig) -> None:
        if data.window:
            raise EvaluatorDataError(
                "the evaluator trains on whole motions: set data.window=null (stage=evaluator does)"
            )
        self.cfg, self.evaluator_cfg = data, evaluator
        self.shard_set = ShardSet(resolve_path(data.shards))
        self.normalizer = self.shard_set.normalizer()
        spec = ExampleSpec(window=None, max_frames=data.max_frames)
        train_shards = ShardIndexDataset(self.shard_set, data.train_split, spec, normalize=False)
        # One view serves both when validation reads the training split: its indexes are read once.
        val_shards = (
            train_shards
            if data.val_split == data.train_split
            else ShardIndexDataset(self.shard_set, data.val_split, spec, normalize=False)
        )
        stored = stored_captions(self.shard_set, data.seed, data.train_split, data.val_split, evaluator.tagger)
        if stored is None:
            stored = self._from_every_caption(train_shards, val_shards)
        train_items, self.val_items = stored.captioned[data.train_split], stored.captioned[data.val_split]
        for split, shards, items in (
            (data.train_split, train_shards, train_items),
            (data.val_split, val_shards, self.val_items),
        ):
            if len(items) < len(shards):
                rank_zero_warn(
                    f"evaluator: {len(shards) - len(items)} of the {len(shards)} motions of split {split!r} "
                    "have no caption and are left out"
                )
            if len(items) < 2:
                raise EvaluatorDataError(
                    f"split {split!r} of {self.shard_set.root} holds {len(items)} captioned "
                    "motions; contrastive training and validation need at least 2"
                )
        self.tagger = stored.tagger
        self.vocab = vocabulary_from_files(evaluator) or stored.vocabulary
        self.captions = CaptionEncoder(self.vocab, self.tagger, evaluator.max_words)
        self.datamodule = StageDataModule(
            data,
            PairDataset(train_shards, train_items, spec, data.seed),
            PairDataset(val_shards, self.val_items, spec, data.seed),
            PairCollate(float32_stats(self.normalizer), self.captions),
        )

    def _from_every_caption(self, train: ShardIndexDataset, val: ShardIndexDataset) -> StoredCaptions:
        """What the shard builder stores in evaluator_captions.json, worked out here (one read of
        every sample of both splits, and the tagger fit)."""
        train_items, train_captions = _captioned(train)
        val_items = train_items if val is train else _captioned(val)[0]
        if self.evaluator_cfg.tagger is not None:
            tagger = CaptionTagger.load(self.evaluator_cfg.tagger)
        else:
            tagger, _ = fit_tagger(train_captions, self.cfg.seed)
        vocabulary = learned_vocabulary(caption_tokens(c, tagger) for c in train_captions)
        return StoredCaptions({self.cfg.train_split: train_items, self.cfg.val_split: val_items}, tagger, vocabulary)
