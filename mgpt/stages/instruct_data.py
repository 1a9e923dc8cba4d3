"""Instruction-tuning data: pairs read from pair shards, or templates filled on the fly.

Both sources give map-style datasets keyed by (index, epoch) (see mgpt/data/datamodule.py) whose
examples record their task. `tasks` restricts the data to some tasks (task-specific fine-tuning,
`data.tasks=[t2m]`). Task sampling (`instruct.sampling`):
  balanced  each allowed task with probability proportional to instruct.task_weights (default 1);
  natural   the data's own mix: a pair as drawn (pair shards), or a random task among those the
            drawn motion can serve (token shards).
Lengths in prompts and answers are the true length (frames at 20 fps, or seconds); motion
prediction shows the first 20% of the codes, in-between masks a random span of about half of
them (model.lm.completion).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
from torch.utils.data import Dataset

from mgpt.data.datamodule import FixedExamples
from mgpt.data.sampler import choice_cdf, choice_from_cdf, example_rng, split_key
from mgpt.data.schema import PairSample
from mgpt.lm.config import LMConfig
from mgpt.lm.examples import ExampleTooLongError, Seq2SeqExample, instruction_example
from mgpt.lm.stage_config import TASK_SAMPLING
from mgpt.lm.vocab import MotionVocab
from mgpt.stages.token_data import (
    TokenDataError,
    TokenItem,
    TokenSplit,
    check_tasks,
    draw_template_sample,
)


def task_probabilities(tasks: Sequence[str], sampling: str, task_weights: Mapping[str, float]) -> np.ndarray | None:
    """Probabilities over `tasks` for balanced sampling; None for natural sampling."""
    if sampling not in TASK_SAMPLING:
        raise TokenDataError(f"instruct.sampling must be one of {TASK_SAMPLING}, got {sampling!r}")
    unknown = sorted(set(task_weights) - set(check_tasks(None)))
    if unknown:
        raise TokenDataError(f"instruct.task_weights names unknown task(s) {unknown}")
    if sampling == "natural":
        if task_weights:
            raise TokenDataError("instruct.task_weights only apply to sampling=balanced; drop them or switch")
        return None
    w = np.array([float(task_weights.get(t, 1.0)) for t in tasks])
    if not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise TokenDataError(f"instruct.task_weights must be finite, >= 0 and not all 0 over {list(tasks)}")
    return w / w.sum()


class InstructFromTokens(Dataset):
    """Templates filled on the fly from token-shard motions."""

    def __init__(
        self,
        items: Sequence[TokenItem],
        vocab: MotionVocab,
        lm: LMConfig,
        tasks: Sequence[str] | None = None,
        sampling: str = "balanced",
        task_weights: Mapping[str, float] | None = None,
        seed: int = 0,
        require_all: bool = True,
    ) -> None:
        self.items, self.vocab, self.lm, self.seed = TokenSplit.of(items), vocab, lm, seed
        wanted = check_tasks(tasks)
        serves = {t: self.items.serves(t) for t in wanted}  # per task, a boolean per motion
        self.missing_tasks = [t for t in wanted if not serves[t].any()]
        self.tasks = [t for t in wanted if serves[t].any()]
        if not self.tasks:
            raise TokenDataError(f"no motion can serve any of the tasks {wanted} (captions or codes missing)")
        if tasks is not None and require_all and self.missing_tasks:
            raise TokenDataError(f"data.tasks asks for {self.missing_tasks}, which no motion of the data can serve")
        self.serves = {t: serves[t] for t in self.tasks}
        self.eligible = {t: np.flatnonzero(serves[t]) for t in self.tasks}
        self.pool = np.flatnonzero(np.logical_or.reduce(list(self.serves.values())))
        self.unusable = len(self.items) - len(self.pool)
        self.probs = task_probabilities(self.tasks, sampling, dict(task_weights or {}))
        self.task_cdf = choice_cdf(self.probs) if self.probs is not None else None

    def __len__(self) -> int:
        return len(self.pool)

    def __getitem__(self, key) -> Seq2SeqExample:
        index, epoch = split_key(key)
        rng = example_rng(self.seed, epoch, index)
        row = int(self.pool[index])
        if self.probs is None:
            choices = [t for t in self.tasks if self.serves[t][row]]
            task = choices[int(rng.integers(len(choices)))]
        else:
            task = self.tasks[choice_from_cdf(rng, self.task_cdf)]
            if not self.serves[task][row]:  # another motion that serves the drawn task
                row = int(self.eligible[task][int(rng.integers(len(self.eligible[task])))])
        return self.example(row, task, rng)

    def example(self, row: int, task: str, rng: np.random.Generator) -> Seq2SeqExample:
        template_id, sample = draw_template_sample(self.items[row], task, rng)
        return instruction_example(task, template_id, sample, self.vocab, self.lm, rng=rng)

    def validation_set(self, seed: int, draws_per_motion: int = 1) -> FixedExamples:
        """Every (motion, task) it can serve, `draws_per_motion` times with fixed templates."""
        keys = [
            (row, task, d)
            for row in range(len(self.items))
            for task in self.tasks
            if self.serves[task][row]
            for d in range(draws_per_motion)
        ]
        return FixedExamples(keys, functools.partial(self._fixed_example, seed))

    def _fixed_example(self, seed: int, key: tuple[int, str, int]) -> Seq2SeqExample:
        row, task, draw = key
        return self.example(row, task, example_rng(seed, draw, row, salt=1 + self.tasks.index(task)))


def pair_example(pair: PairSample, vocab: MotionVocab, lm: LMConfig) -> Seq2SeqExample:
    example = Seq2SeqExample(vocab.encode(pair.input), vocab.encode(pair.target), pair.task)
    if len(example.input_ids) > lm.max_source_len or len(example.labels) > lm.max_target_len:
        raise ExampleTooLongError(
            f"pair {pair.id} ({pair.task}): {len(example.input_ids)} input / {len(example.labels)} target tokens "
            f"exceed max_source_len={lm.max_source_len} / max_target_len={lm.max_target_len}"
        )
    return example


class InstructFromPairs(Dataset):
    """Pairs of pair shards (already rendered text), tokenised when drawn."""

    def __init__(
        self,
        pairs: Sequence[PairSample],
        vocab: MotionVocab,
        lm: LMConfig,
        tasks: Sequence[str] | None = None,
        sampling: str = "balanced",
        task_weights: Mapping[str, float] | None = None,
        seed: int = 0,
        require_all: bool = True,
    ) -> None:
        self.vocab, self.lm, self.seed = vocab, lm, seed
        wanted = check_tasks(tasks)
        self.pairs = [p for p in pairs if p.task in wanted]
        present = {p.task for p in self.pairs}
        self.tasks = [t for t in wanted if t in present]
        if not self.tasks:
            raise TokenDataError(f"the pair shards hold no pair of the tasks {wanted}")
        if tasks is not None and require_all and len(self.tasks) != len(wanted):
            raise TokenDataError(f"data.tasks asks for {sorted(set(wanted) - present)}, absent from the pair shards")
        self.by_task = {t: [i for i, p in enumerate(self.pairs) if p.task == t] for t in self.tasks}
        self.probs = task_probabilities(self.tasks, sampling, dict(task_weights or {}))
        self.task_cdf = choice_cdf(self.probs) if self.probs is not None else None

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, key) -> Seq2SeqExample:
        index, epoch = split_key(key)
        if self.probs is None:
            return pair_example(self.pairs[index], self.vocab, self.lm)
        rng = example_rng(self.seed, epoch, index)
        task = self.tasks[choice_from_cdf(rng, self.task_cdf)]
        rows = self.by_task[task]
        # The index walks the task's pairs; the epoch shifts the walk so small tasks cycle through
        # all their pairs over the passes.
        return pair_example(self.pairs[rows[(index + epoch * len(self.pairs)) % len(rows)]], self.vocab, self.lm)

    def validation_set(self) -> FixedExamples:
        return FixedExamples(list(range(len(self.pairs))), self._fixed_example)

    def _fixed_example(self, i: int) -> Seq2SeqExample:
        return pair_example(self.pairs[i], self.vocab, self.lm)
