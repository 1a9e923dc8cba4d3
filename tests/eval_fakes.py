"""Procedural motion shards and a random-weight tiny evaluator for the protocol and evaluate tests."""

from __future__ import annotations

from pathlib import Path

import torch

from mgpt.data.loader import ShardSet
from mgpt.data.procedural import ProceduralConfig, iter_records
from mgpt.data.shards import ShardBuildOptions, build_motion_shards
from mgpt.eval.protocol_data import load_split
from mgpt.evaluator.checkpoint import LoadedEvaluator
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.model import EvaluatorModel
from mgpt.evaluator.pos_tagger import CaptionTagger
from mgpt.stages.evaluator_data import learned_vocabulary


def procedural_shards(
    out: Path, num_motions: int, seed: int = 0, splits: tuple[float, float, float] = (0.7, 0.1, 0.2)
) -> Path:
    """A motion shard set of procedural motions (HumanML3D features, captions with word/POS tokens)."""
    records = iter_records(ProceduralConfig(num_motions=num_motions, seed=seed, split_fractions=splits))
    build_motion_shards(records, out, ShardBuildOptions(), source={"kind": "procedural"}, command=["test"])
    return out


def random_evaluator(shards: Path, seed: int = 0) -> LoadedEvaluator:
    """A tiny evaluator with random weights, learned-word vocabulary and a tagger fitted on the train captions."""
    entries, _ = load_split(shards, "train")
    captions = [c for e in entries for c in e.captions]
    vocab = learned_vocabulary([c.tokens for c in captions])
    tagger, _ = CaptionTagger.fit([(c.text, c.tokens) for c in captions if c.tokens], iterations=2)
    torch.manual_seed(seed)
    model = EvaluatorModel(EvaluatorConfig.tiny(), vocab_size=len(vocab)).eval()
    return LoadedEvaluator(model, vocab, ShardSet(shards).normalizer(), tagger, source="random")
