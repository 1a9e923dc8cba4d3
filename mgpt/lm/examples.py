"""Training examples for the LM stages: token ids in, token ids out, and their collation.

The pre-training stage mixes `span_corruption_example` (over motion, text, or both) with
supervised translation (`instruction_example` of t2m / m2t); the instruction stage draws every
task with `random_instruction_example`. Sequences longer than the configured limits raise
ExampleTooLongError (the caller counts or filters them); nothing is truncated silently.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mgpt.lm.config import LMConfig, SpanCorruptionConfig
from mgpt.lm.span_corruption import corrupt
from mgpt.lm.templates import TemplateError, TemplateSample, fill, load_templates
from mgpt.lm.vocab import MotionVocab

SPAN_SOURCES = ("motion", "text", "mixed")
# Label value ignored by the loss (torch's cross-entropy default, used by transformers' T5).
IGNORE_INDEX = -100


class ExampleTooLongError(ValueError):
    """An example longer than max_source_len / max_target_len."""


@dataclass
class Seq2SeqExample:
    input_ids: list[int]  # ends with eos
    labels: list[int]  # ends with eos
    task: str


def _checked(example: Seq2SeqExample, cfg: LMConfig) -> Seq2SeqExample:
    if len(example.input_ids) > cfg.max_source_len or len(example.labels) > cfg.max_target_len:
        raise ExampleTooLongError(
            f"{example.task}: {len(example.input_ids)} input / {len(example.labels)} target tokens exceed "
            f"max_source_len={cfg.max_source_len} / max_target_len={cfg.max_target_len}"
        )
    return example


def instruction_example(
    task: str,
    template_id: int,
    sample: TemplateSample,
    vocab: MotionVocab,
    cfg: LMConfig,
    split: str = "train",
    rng: np.random.Generator | None = None,
) -> Seq2SeqExample:
    """One filled template; `rng` draws the training variations (in-between span, range bounds)."""
    source, target = fill(task, template_id, sample, vocab, split, cfg.completion, rng)
    return _checked(Seq2SeqExample(vocab.encode(source), vocab.encode(target), task), cfg)


def random_instruction_example(
    sample: TemplateSample,
    vocab: MotionVocab,
    cfg: LMConfig,
    rng: np.random.Generator,
    tasks: Sequence[str] | None = None,
) -> Seq2SeqExample:
    """A random task (among `tasks`, default all) and train template that the sample can fill;
    tasks the sample cannot serve (no caption, too few codes for in-between) are skipped."""
    templates = load_templates("train")
    names = list(tasks) if tasks is not None else list(templates)
    for task in rng.permutation(names):
        template_id = int(rng.integers(len(templates[task])))
        try:
            return instruction_example(str(task), template_id, sample, vocab, cfg, rng=rng)
        except TemplateError:
            continue
    raise TemplateError(f"the sample fills no template of the tasks {names}")


def span_corruption_example(
    sample: TemplateSample,
    vocab: MotionVocab,
    cfg: LMConfig,
    rng: np.random.Generator,
    source: str = "motion",
    span_cfg: SpanCorruptionConfig | None = None,
) -> Seq2SeqExample:
    """Span corruption of the motion string, the caption, or the caption followed by the motion."""
    if source not in SPAN_SOURCES:
        raise ValueError(f"source must be one of {SPAN_SOURCES}, got {source!r}")
    if source == "motion":  # added tokens only: their ids, without a pass through the tokenizer
        ids = vocab.motion_ids(sample.codes)
    else:
        parts = [sample.caption.strip()] + ([vocab.motion_to_string(sample.codes)] if source == "mixed" else [])
        ids = vocab.encode(" ".join(parts), add_eos=False)
    pair = corrupt(ids, vocab.sentinel_ids, span_cfg or cfg.span_corruption, rng)
    example = Seq2SeqExample(pair.inputs + [vocab.eos_id], pair.targets + [vocab.eos_id], f"span_{source}")
    return _checked(example, cfg)


def _padded(rows: Sequence[Sequence[int]], fill: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows right-padded with `fill` into one (B, longest) long tensor, and the mask of real
    entries: one copy of all the ids into the batch instead of a tensor per row."""
    lengths = np.fromiter(map(len, rows), dtype=np.int64, count=len(rows))
    mask = np.arange(int(lengths.max())) < lengths[:, None]
    out = np.full(mask.shape, fill, dtype=np.int64)
    out[mask] = np.fromiter(itertools.chain.from_iterable(rows), dtype=np.int64, count=int(lengths.sum()))
    return torch.from_numpy(out), torch.from_numpy(mask.astype(np.int64))


def collate(examples: Sequence[Seq2SeqExample], pad_id: int) -> dict[str, torch.Tensor]:
    """Right-padded input_ids / attention_mask, and labels with IGNORE_INDEX on padding."""
    input_ids, attention_mask = _padded([e.input_ids for e in examples], pad_id)
    labels, _ = _padded([e.labels for e in examples], IGNORE_INDEX)
    return {"input_ids": input_ids, "attention_mask": attention_mask, "labels": labels}


def length_key(example: Seq2SeqExample) -> tuple[int, int]:
    """What a length pool sorts by (mgpt.data.length_pool): the target length in steps of 8 tokens,
    then the source length. Targets first because a decoder position costs more than an encoder
    one (self- and cross-attention, the output layer over the whole vocabulary); the steps let
    rows of about the same target length be grouped by source length too. On the real-mocap
    instruction data this left 65 padded positions per row (source + target) where the sum of the
    two lengths left 78 and no pools 109."""
    return len(example.labels) // 8, len(example.input_ids)


def target_tokens(example: Seq2SeqExample) -> int:
    """The tokens of `example` that the LM loss averages over (every label; padding is added later)."""
    return len(example.labels)


def collate_with_tasks(examples: Sequence[Seq2SeqExample], pad_id: int) -> dict[str, Any]:
    """`collate`, plus the task of every row (the LM stages log their loss per task)."""
    batch: dict[str, Any] = collate(examples, pad_id)
    batch["task"] = [e.task for e in examples]
    return batch
