"""What building an LM stage needs from the run config: the LM settings, the token data, the
codebook size, and a pre-trained LM to start from (`init_from`)."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from lightning.pytorch.utilities import rank_zero_warn
from omegaconf import OmegaConf
from torch.utils.data import Dataset
from transformers import T5ForConditionalGeneration

from mgpt.bundle.spec import LM_DIR
from mgpt.checkpoint.dcp import load_model_weights
from mgpt.checkpoint.digests import verify_checkpoint
from mgpt.checkpoint.folders import find_checkpoint, is_complete
from mgpt.data.datamodule import StageDataModule, resolve_path
from mgpt.data.length_pool import LengthPooling
from mgpt.lm.config import LMConfig
from mgpt.lm.examples import collate_with_tasks, length_key, target_tokens
from mgpt.lm.model import set_dropout
from mgpt.lm.stage_vocab import has_vocab
from mgpt.lm.vocab import MotionVocab
from mgpt.stages.token_data import (
    TOKEN_KIND,
    TokenDataError,
    TokenSplit,
    codebook_size_of,
    load_token_split,
    open_token_set,
    read_manifest,
)


def lm_config(cfg: Any) -> LMConfig:
    lm = OmegaConf.to_object(cfg.model.lm) if OmegaConf.is_config(cfg.model.lm) else cfg.model.lm
    if not isinstance(lm, LMConfig):
        raise TypeError(f"model.lm must be an LMConfig (structured config), got {type(lm).__name__}")
    return lm


def token_root(cfg: Any) -> Path | str:
    """The token-shard folder, or its URL (mgpt.data.remote: each shard is read whole through gopen)."""
    return resolve_path(str(cfg.data.shards))


def token_codebook_size(cfg: Any) -> int:
    """The codebook size the token shards record, else model.vq.codebook_size."""
    manifest = read_manifest(token_root(cfg), TOKEN_KIND)
    recorded = codebook_size_of(manifest)
    return int(recorded if recorded is not None else cfg.model.vq.codebook_size)


def load_items(cfg: Any, split: str, codebook_size: int, required: bool = True) -> TokenSplit | None:
    """The split's motions; None for a missing optional split. Codes outside the codebook raise."""
    root = token_root(cfg)
    shard_set = open_token_set(root)
    if split not in shard_set.splits:
        if required:
            raise TokenDataError(f"{root} has no {split!r} split (has {', '.join(shard_set.splits)})")
        return None
    items = load_token_split(shard_set, split)
    columns = items.columns
    outside = np.flatnonzero((columns.codes < 0) | (columns.codes >= codebook_size))
    if len(outside):
        motion = int(np.searchsorted(columns.code_offsets, outside[0], side="right")) - 1
        raise TokenDataError(
            f"{root}: motion {columns.ids[motion]} has codes outside 0..{codebook_size - 1} "
            "(token shards of another tokenizer?)"
        )
    return items


def report_unused(what: str, unusable: int, total: int, missing_tasks: list[str] | None = None) -> None:
    """Say (once, on rank 0) what part of the data a stage cannot use, instead of dropping it silently."""
    if unusable:
        rank_zero_warn(
            f"{what}: {unusable} of {total} motions can serve no task of this stage (no codes, or no "
            "caption for the text tasks); they are left out"
        )
    if missing_tasks:
        rank_zero_warn(f"{what}: no motion can serve the task(s) {missing_tasks}; they are left out")


# How the LM stages pool their examples for `data.length_pool_batches` (mgpt.data.length_pool).
LM_POOLING = LengthPooling(length_key, loss_tokens=target_tokens)


def datamodule(cfg: Any, train_set: Dataset, val_set: Dataset | None, pad_id: int) -> StageDataModule:
    collate = functools.partial(collate_with_tasks, pad_id=pad_id)
    return StageDataModule(cfg.data, train_set, val_set, collate, pooling=LM_POOLING)


class InitFromError(ValueError):
    """`init_from` names nothing an LM can be started from."""


def _transformers_folder(path: Path) -> Path | None:
    """The transformers model folder of an exported bundle (its lm/ folder) or of a plain export."""
    for folder in (path / LM_DIR, path):
        if (folder / "config.json").is_file() and has_vocab(folder):
            return folder
    return None


def init_vocab(init_from: str, verify_sha256: bool = True) -> MotionVocab:
    """The vocabulary stored with a pre-trained LM (checkpoint folder, verified first, or exported bundle)."""
    path = find_checkpoint(init_from) or Path(init_from)
    if is_complete(path):
        verify_checkpoint(path, sha256=verify_sha256)
    folder = path if is_complete(path) and has_vocab(path) else _transformers_folder(path)
    if folder is None:
        raise InitFromError(
            f"init_from={init_from}: neither a complete checkpoint folder of an LM stage (COMPLETE "
            "marker and motion_vocab.json) nor an exported bundle (lm/ with config.json)"
        )
    return MotionVocab.from_pretrained(folder)


def init_model(init_from: str, module: Any, lm: LMConfig, vocab: MotionVocab, verify_sha256: bool = True) -> None:
    """Load the pre-trained weights into `module.model` (an LMTask): from a sharded checkpoint
    folder of an LM stage, or from an exported bundle's transformers folder."""
    path = find_checkpoint(init_from) or Path(init_from)
    if is_complete(path):
        saved = path / "config.yaml"
        if saved.is_file():
            preset = OmegaConf.select(OmegaConf.load(saved), "model.lm.preset")
            if preset is not None and preset != lm.preset:
                raise InitFromError(f"init_from={init_from} holds a {preset!r} LM but model.lm.preset is {lm.preset!r}")
        load_model_weights(path, module, verify_sha256=verify_sha256)
        return
    folder = _transformers_folder(path)
    if folder is None:
        raise InitFromError(f"init_from={init_from}: no model weights there")
    try:
        loaded = T5ForConditionalGeneration.from_pretrained(str(folder))
    except (OSError, ValueError) as err:
        raise InitFromError(f"init_from={init_from}: cannot load the model: {err}") from err
    if loaded.config.vocab_size != len(vocab):
        raise InitFromError(f"init_from={init_from}: model vocabulary {loaded.config.vocab_size} != {len(vocab)}")
    set_dropout(loaded, lm.dropout_rate, lm.attention_dropout_rate)  # model.lm's, not the bundle's
    # from_pretrained returns eval mode, and Lightning keeps a submodule's mode (dropout would be off).
    module.model = loaded.train()
