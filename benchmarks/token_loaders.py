"""The LM stages' data for benchmarks/bench_loader.py: token shards built as the pipeline builds
them, the pre-training and instruction-tuning stages' train loaders as the stages build them,
and the eager per-file baseline they are compared with.

Token shards: `data_pipelines.build_token_shards` (the pipeline's step 3) over the benchmark's
motion shards, with the quickstart's tiny tokenizer (`model/vq=tiny`) at random weights, saved as
a checkpoint the way the tokenizer stage saves one. What the loaders cost depends on the number
of motions, captions and codes, not on which codes a trained tokenizer would give.

Stage loaders: the config `mgpt-train experiment=quickstart stage=<stage>` composes with the
quickstart's LM batch (`data.batch_size=32`, launch/tiny_stages.sh), then what the stage's
`build` does for its data (`load_items`, `pretrain.datasets` / `instruct.datasets`, the LM
datamodule) and its train loader. The vocabulary is built once beforehand (both sides need the
same one, and building it is the model's set-up, not the loader's).

Baseline ("eager"): the folder a user would write from the same data, one `codes/<id>.npy` and
one `texts/<id>.txt` (HumanML3D caption lines) per motion and a `train.txt` of ids and frame
counts; read completely at start-up, one file at a time; each item's example drawn by the same
dataset class, its texts (motion strings included) tokenized with the transformers tokenizer's
call per text, each batch
padded one item at a time. "same_collate": the same folder with the stage's own tokenization and
collate, so only the reads differ.
"""

from __future__ import annotations

import functools
import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from torch.utils.data import DataLoader

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from data_pipelines.build_token_shards import build_token_shards
from mgpt.checkpoint.dcp import save_sharded
from mgpt.data.config import loader_workers
from mgpt.data.loader import ShardSet
from mgpt.data.records import Caption
from mgpt.lm.examples import IGNORE_INDEX, collate_with_tasks
from mgpt.lm.stage_vocab import build_stage_vocab
from mgpt.lm.vocab import MotionVocab
from mgpt.stages import instruct, pretrain
from mgpt.stages.instruct_data import InstructFromTokens
from mgpt.stages.lm_setup import datamodule, lm_config, load_items, token_codebook_size
from mgpt.stages.token_data import TokenItem, load_token_split
from mgpt.vq.checkpoint import TOKENIZER_FILE, tokenizer_description
from mgpt.vq.config import vq_config_from_preset
from mgpt.vq.model import MotionVQVAE

CONF = Path(__file__).resolve().parents[1] / "mgpt" / "conf"
LM_BATCH = 32  # launch/tiny_stages.sh: data.batch_size=32 for pre-training and instruction tuning
FPS, FRAMES_PER_CODE = 20.0, 4  # what the baseline folder's reader assumes, as a user's script would


class _Holder(torch.nn.Module):
    """The tokenizer stage's Lightning module holds its model as `model` (the checkpoint's keys)."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model


def random_tokenizer(motion_shards: Path, out: Path) -> Path:
    """A checkpoint folder of the quickstart's tokenizer with random weights (its codebook seeded
    by one training-mode pass, as the first training step seeds it)."""
    shard_set = ShardSet(motion_shards)
    torch.manual_seed(0)
    model = MotionVQVAE(vq_config_from_preset("tiny", feature_dim=shard_set.feature_dim))
    model.train()
    with torch.no_grad():
        model(torch.randn(8, 64, shard_set.feature_dim))
    model.eval()
    description = tokenizer_description(model, shard_set.normalizer(), str(shard_set.manifest.get("skeleton")))
    path = out / "step-00000001"
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="torch.distributed is disabled")
        save_sharded(path, _Holder(model), [], {"global_step": 1}, {TOKENIZER_FILE: json.dumps(description)})
    return path


def build_tokens(motion_shards: Path, work: Path) -> Path:
    """Token shards of the motion shards (built once per work folder) and the per-file folder."""
    tokens = work / "tokens"
    if not (tokens / "manifest.json").is_file():
        build_token_shards(motion_shards, random_tokenizer(motion_shards, work / "tokenizer"), tokens, overwrite=True)
        write_token_folder(load_token_split(tokens, "train"), work / "token_folder")
    return tokens


def write_token_folder(items: list[TokenItem], root: Path) -> None:
    for sub in ("codes", "texts"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    for item in items:
        np.save(root / "codes" / f"{item.id}.npy", item.codes.astype(np.int16))
        lines = [f"{c.text}#{' '.join(c.tokens)}#{c.start}#{c.end}" for c in item.captions]
        (root / "texts" / f"{item.id}.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (root / "train.txt").write_text("".join(f"{item.id} {item.num_frames}\n" for item in items))


def read_token_folder(root: Path) -> list[TokenItem]:
    """The eager reader: one np.load and one caption file per motion, at start-up."""
    items = []
    for line in (root / "train.txt").read_text().splitlines():
        motion_id, frames = line.split()
        codes = np.load(root / "codes" / f"{motion_id}.npy", allow_pickle=False).astype(np.int64)
        captions = []
        for text_line in (root / "texts" / f"{motion_id}.txt").read_text(encoding="utf-8").splitlines():
            parts = text_line.split("#")
            if len(parts) == 4:
                captions.append(Caption(parts[0], parts[1].split(), float(parts[2]), float(parts[3])))
        items.append(TokenItem(motion_id, codes, captions, int(frames), FPS, FRAMES_PER_CODE))
    return items


class CallTokenizedVocab:
    """The stage's vocabulary, each text tokenized through the transformers tokenizer's call (what
    a script using transformers writes) instead of the stage's direct call of its Rust tokenizer."""

    def __init__(self, vocab: MotionVocab) -> None:
        self._vocab = vocab

    def __getattr__(self, name: str) -> Any:
        if name == "_vocab":  # not set yet (a copy being unpickled in a loader worker)
            raise AttributeError(name)
        return getattr(self._vocab, name)

    def encode(self, text: str, add_eos: bool = True) -> list[int]:
        return self._vocab.tokenizer(text, add_special_tokens=add_eos)["input_ids"]

    def motion_ids(self, codes: Any) -> list[int]:
        return self.encode(self._vocab.motion_to_string(codes), add_eos=False)  # the motion string tokenized


def per_item_pad(examples: list, pad_id: int) -> dict[str, Any]:
    """The baseline's collate: each row made a tensor of its own and copied into the batch."""
    width_in = max(len(e.input_ids) for e in examples)
    width_out = max(len(e.labels) for e in examples)
    input_ids = torch.full((len(examples), width_in), pad_id, dtype=torch.long)
    attention_mask = torch.zeros((len(examples), width_in), dtype=torch.long)
    labels = torch.full((len(examples), width_out), IGNORE_INDEX, dtype=torch.long)
    for row, e in enumerate(examples):
        input_ids[row, : len(e.input_ids)] = torch.tensor(e.input_ids)
        attention_mask[row, : len(e.input_ids)] = 1
        labels[row, : len(e.labels)] = torch.tensor(e.labels)
    return {
        "input_ids": input_ids,
        "attention_mask": attention_mask,
        "labels": labels,
        "task": [e.task for e in examples],
    }


def stage_config(stage: str, tokens: Path, workers: int | None) -> Any:
    overrides = [
        "experiment=quickstart",
        f"stage={stage}",
        f"data.shards={tokens}",
        f"data.batch_size={LM_BATCH}",
        "data.val_split=none",  # the benchmark's shards have a train split only: no validation set
        "model.lm.dropout_rate=0.0",
        # The stages' own default (automatic), not the quickstart's 0, unless --workers says.
        f"data.num_workers={'null' if workers is None else workers}",
    ]
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose("config", overrides=overrides)


def lm_loaders(stage: str, tokens: Path, folder: Path, workers: int | None) -> tuple[dict[str, Callable], int]:
    """{stage, eager, same_collate}: each a function building that train loader from nothing
    but the shared vocabulary; and the resolved loader worker count."""
    cfg = stage_config(stage, tokens, workers)
    lm = lm_config(cfg)
    codebook_size = token_codebook_size(cfg)
    captions = load_token_split(tokens, "train").caption_texts()
    vocab = build_stage_vocab(lm, codebook_size, captions, None)
    resolved = loader_workers(cfg.data.num_workers)

    def train_set(items: list[TokenItem] | None, vocab_: Any):
        if stage == "pretrain":
            items = items if items is not None else load_items(cfg, cfg.data.train_split, token_codebook_size(cfg))
            return pretrain.datasets(cfg, vocab_, lm, items, None)[0]
        if items is None:
            return instruct.datasets(cfg, vocab_, lm)[0]
        sampling, weights = str(cfg.instruct.sampling), dict(cfg.instruct.task_weights or {})
        return InstructFromTokens(items, vocab_, lm, None, sampling, weights, int(cfg.data.seed))

    def stage_loader() -> DataLoader:
        return datamodule(cfg, train_set(None, vocab), None, vocab.pad_id).train_dataloader()

    def folder_loader(naive: bool) -> DataLoader:
        items = read_token_folder(folder)
        data = train_set(items, CallTokenizedVocab(vocab) if naive else vocab)
        pad = per_item_pad if naive else collate_with_tasks
        module = datamodule(cfg, data, None, vocab.pad_id)
        module.collate_fn = functools.partial(pad, pad_id=vocab.pad_id)
        return module.train_dataloader()

    return {
        "stage": stage_loader,
        "eager": lambda: folder_loader(True),
        "same_collate": lambda: folder_loader(False),
    }, resolved
