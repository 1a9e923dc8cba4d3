"""Stage `instruct`: instruction tuning over every task (or `data.tasks`), from a pre-trained LM.

    mgpt-train stage=instruct init_from=runs/pretrain/<run>/checkpoints/step-00300000 \\
        data.shards=data/humanml3d/tokens [instruct.pairs=data/humanml3d/pairs] [data.tasks=[t2m]]

`init_from`: a checkpoint folder of an LM stage (weights and vocabulary) or a transformers folder
with a motion vocabulary; without it the LM starts from model.lm (preset or pretrained T5) with a
vocabulary built as in pre-training. Data: pair shards (instruct.pairs) or templates filled on
the fly from the token shards (data.shards); the validation loss is reported per task.
"""

from __future__ import annotations

from typing import Any

from omegaconf import OmegaConf

from mgpt.lm.config import RANDOM_INIT
from mgpt.lm.model import build_model, check_precision, check_start
from mgpt.lm.stage_vocab import build_stage_vocab
from mgpt.stages.instruct_data import InstructFromPairs, InstructFromTokens
from mgpt.stages.lm_module import LMTask
from mgpt.stages.lm_setup import (
    datamodule,
    init_model,
    init_vocab,
    lm_config,
    load_items,
    report_unused,
    token_codebook_size,
)
from mgpt.stages.token_data import PAIR_KIND, load_pair_split, read_manifest


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node) if OmegaConf.is_config(node) else node


def datasets(cfg: Any, vocab, lm):
    """The training data and the per-task validation set (benchmarks/bench_loader.py times the
    training one as the stage builds it)."""
    tasks = _plain(cfg.data.tasks)
    sampling, weights = str(cfg.instruct.sampling), dict(_plain(cfg.instruct.task_weights) or {})
    seed = int(cfg.data.seed)
    if cfg.instruct.pairs:
        splits = read_manifest(cfg.instruct.pairs, PAIR_KIND)["splits"]
        train = InstructFromPairs(
            load_pair_split(cfg.instruct.pairs, cfg.data.train_split), vocab, lm, tasks, sampling, weights, seed
        )
        val = None
        if cfg.data.val_split in splits:
            val = InstructFromPairs(
                load_pair_split(cfg.instruct.pairs, cfg.data.val_split),
                vocab,
                lm,
                train.tasks,
                "natural",
                None,
                seed,
                require_all=False,
            ).validation_set()
        return train, val
    train_items = load_items(cfg, cfg.data.train_split, vocab.codebook_size)
    val_items = load_items(cfg, cfg.data.val_split, vocab.codebook_size, required=False)
    train = InstructFromTokens(train_items, vocab, lm, tasks, sampling, weights, seed)
    report_unused("instruct", train.unusable, len(train_items), train.missing_tasks)
    val = None
    if val_items:
        val = InstructFromTokens(
            val_items, vocab, lm, train.tasks, "natural", None, seed, require_all=False
        ).validation_set(seed, int(cfg.instruct.val_draws_per_motion))
    return train, val


def build(cfg: Any):
    check_precision(cfg.trainer.precision)
    lm = lm_config(cfg)
    if cfg.init_from:
        vocab = init_vocab(cfg.init_from, bool(cfg.trainer.verify_checkpoint_sha256))
        lm.pretrained = RANDOM_INIT  # the weights come from init_from
        start = {"lm_start": "init_from", "init_from": str(cfg.init_from)}
    else:
        start = check_start(lm)
        codebook_size = token_codebook_size(cfg)
        captions = load_items(cfg, cfg.data.train_split, codebook_size).caption_texts()
        vocab = build_stage_vocab(lm, codebook_size, captions, cfg.pretrain.vocab)
    train_set, val_set = datasets(cfg, vocab, lm)
    module = LMTask(build_model(lm, vocab), vocab, train_set.tasks, cfg.optim, int(cfg.trainer.max_steps))
    if cfg.init_from:
        init_model(cfg.init_from, module, lm, vocab, bool(cfg.trainer.verify_checkpoint_sha256))
    module.start = start
    return module, datamodule(cfg, train_set, val_set, vocab.pad_id)
