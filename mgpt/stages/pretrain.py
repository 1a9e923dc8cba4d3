"""Stage `pretrain`: the LM on the pre-training mixture (span corruption + translation).

    mgpt-train stage=pretrain recipe=paper-small model.lm.pretrained=/models/flan-t5-small data.shards=data/humanml3d/tokens

The model starts from model.lm.pretrained (a local Flan-T5 / T5 folder of the preset's
architecture, the paper's start) or, with model.lm.pretrained=none, from random weights; a
paper-size preset with neither is refused (mgpt.lm.model.check_start), and run.json records
which start was used. The vocabulary is pretrain.vocab (a saved one), the tokenizer of the
pretrained folder (every text id kept, motion tokens appended), or SentencePiece trained on the
train captions and the template texts; it is written into every checkpoint folder, which
instruction tuning then starts from (`init_from=<checkpoint folder>`).
"""

from __future__ import annotations

from typing import Any

from omegaconf import OmegaConf

from mgpt.data.datamodule import FixedExamples
from mgpt.lm.config import LMConfig
from mgpt.lm.model import build_model, check_precision, check_start
from mgpt.lm.stage_vocab import build_stage_vocab
from mgpt.lm.vocab import MotionVocab
from mgpt.stages.lm_module import LMTask
from mgpt.stages.lm_setup import datamodule, lm_config, load_items, report_unused, token_codebook_size
from mgpt.stages.pretrain_data import PretrainMixture
from mgpt.stages.token_data import TokenSplit


def datasets(
    cfg: Any, vocab: MotionVocab, lm: LMConfig, train_items: TokenSplit, val_items: TokenSplit | None
) -> tuple[PretrainMixture, FixedExamples | None]:
    """The training mixture and the per-objective validation set (benchmarks/bench_loader.py
    times the training one as the stage builds it)."""
    mixture = (
        OmegaConf.to_container(cfg.pretrain.mixture)
        if OmegaConf.is_config(cfg.pretrain.mixture)
        else dict(cfg.pretrain.mixture)
    )
    seed = int(cfg.data.seed)
    train_set = PretrainMixture(train_items, vocab, lm, mixture, seed=seed)
    report_unused("pretrain", train_set.unusable, len(train_items))
    val_set = PretrainMixture(val_items, vocab, lm, mixture, seed=seed).validation_set(seed) if val_items else None
    return train_set, val_set


def build(cfg: Any):
    check_precision(cfg.trainer.precision)
    lm = lm_config(cfg)
    start = check_start(lm)
    codebook_size = token_codebook_size(cfg)
    train_items = load_items(cfg, cfg.data.train_split, codebook_size)
    val_items = load_items(cfg, cfg.data.val_split, codebook_size, required=False)
    captions = train_items.caption_texts()
    vocab = build_stage_vocab(lm, codebook_size, captions, cfg.pretrain.vocab)
    train_set, val_set = datasets(cfg, vocab, lm, train_items, val_items)
    module = LMTask(build_model(lm, vocab), vocab, train_set.objectives, cfg.optim, int(cfg.trainer.max_steps))
    module.start = start
    return module, datamodule(cfg, train_set, val_set, vocab.pad_id)
