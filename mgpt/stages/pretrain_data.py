"""The pre-training mixture over token shards.

Objectives (names recorded on every example, see PRETRAIN_OBJECTIVES):
  span_motion  T5 span corruption of the motion string (boundary tokens and codes)
  span_text    span corruption of a caption
  span_mixed   span corruption of a caption followed by its motion
  t2m, m2t     supervised translation text -> motion and motion -> text (a random train template)

Span corruption follows `model.lm.span_corruption` (15% noise, mean span 3, sentinels). Each
example draws its objective from `pretrain.mixture` among the objectives its motion can serve
(text objectives need a caption), so the mixture is exact on captioned data and leans to the
motion objective where captions are missing. A caption too short to corrupt (one token) is
corrupted together with its motion instead, and the example is recorded as span_mixed.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
from torch.utils.data import Dataset

from mgpt.data.datamodule import FixedExamples
from mgpt.data.sampler import choice_cdf, choice_from_cdf, example_rng, split_key
from mgpt.lm.config import LMConfig
from mgpt.lm.examples import Seq2SeqExample, instruction_example, span_corruption_example
from mgpt.lm.span_corruption import SpanCorruptionError
from mgpt.lm.stage_config import PRETRAIN_OBJECTIVES
from mgpt.lm.vocab import MotionVocab
from mgpt.stages.token_data import TokenItem, TokenSplit, draw_template_sample

_SPAN_SOURCE = {"span_motion": "motion", "span_text": "text", "span_mixed": "mixed"}
_NEEDS_CAPTION = {"span_text", "span_mixed", "t2m", "m2t"}


class MixtureError(ValueError):
    """A pre-training mixture that names unknown objectives or gives them no weight."""


def check_mixture(mixture: Mapping[str, float]) -> dict[str, float]:
    unknown = sorted(set(mixture) - set(PRETRAIN_OBJECTIVES))
    if unknown:
        raise MixtureError(f"pretrain.mixture: unknown objective(s) {unknown}; known: {', '.join(PRETRAIN_OBJECTIVES)}")
    weights = {name: float(mixture.get(name, 0.0)) for name in PRETRAIN_OBJECTIVES}
    bad = {k: w for k, w in weights.items() if not np.isfinite(w) or w < 0}
    if bad:
        raise MixtureError(f"pretrain.mixture: weights must be finite and >= 0, got {bad}")
    if sum(weights.values()) <= 0:
        raise MixtureError("pretrain.mixture: every objective has weight 0")
    return {k: w for k, w in weights.items() if w > 0}


def _serves(items: TokenSplit, objective: str) -> np.ndarray:
    """Per motion: whether it can serve `objective` (codes, and a caption for the text ones)."""
    has_codes = items.num_codes() > 0
    if objective in ("t2m", "m2t"):
        return has_codes & items.serves(objective)
    return has_codes & items.has_caption_text() if objective in _NEEDS_CAPTION else has_codes


class PretrainMixture(Dataset):
    """Map-style: key (index, epoch) -> one example of a drawn objective for motion `index`."""

    def __init__(
        self, items: Sequence[TokenItem], vocab: MotionVocab, lm: LMConfig, mixture: Mapping[str, float], seed: int = 0
    ) -> None:
        self.items, self.vocab, self.lm, self.seed = TokenSplit.of(items), vocab, lm, seed
        self.weights = check_mixture(mixture)
        self.objectives = list(self.weights)
        # Per motion, the objectives it can serve (a boolean row per motion).
        self.serves = np.stack([_serves(self.items, o) for o in self.objectives], axis=1)
        if not self.serves.any():
            raise MixtureError(
                "no motion can serve any objective of the mixture (no codes, or no captions "
                f"for the text objectives {sorted(_NEEDS_CAPTION & set(self.objectives))})"
            )
        self.unusable = int((~self.serves.any(axis=1)).sum())
        self.pool = np.flatnonzero(self.serves.any(axis=1))
        self._cdfs: dict[bytes, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.pool)

    def __getitem__(self, key) -> Seq2SeqExample:
        index, epoch = split_key(key)
        rng = example_rng(self.seed, epoch, index)
        row = int(self.pool[index])
        objective = self.objectives[choice_from_cdf(rng, self._objective_cdf(row))]
        return self.example(row, objective, rng)

    def _objective_cdf(self, row: int) -> np.ndarray:
        """The draw table of the objectives motion `row` can serve, one per pattern of them."""
        serves = self.serves[row]
        key = serves.tobytes()
        if key not in self._cdfs:
            w = np.array([self.weights[o] for o in self.objectives]) * serves
            self._cdfs[key] = choice_cdf(w / w.sum())
        return self._cdfs[key]

    def example(self, row: int, objective: str, rng: np.random.Generator) -> Seq2SeqExample:
        item = self.items[row]
        if objective in ("t2m", "m2t"):
            template_id, sample = draw_template_sample(item, objective, rng)
            return instruction_example(objective, template_id, sample, self.vocab, self.lm, rng=rng)
        views = [v for v in item.views() if v.caption.strip()] if objective != "span_motion" else [item.whole()]
        sample = views[int(rng.integers(len(views)))]
        if objective == "span_mixed" and len(sample.codes) == 0:
            sample = item.whole(sample.caption)
        try:
            return span_corruption_example(sample, self.vocab, self.lm, rng, source=_SPAN_SOURCE[objective])
        except SpanCorruptionError:
            if objective != "span_text":
                raise
            return span_corruption_example(item.whole(sample.caption), self.vocab, self.lm, rng, source="mixed")

    def validation_set(self, seed: int) -> FixedExamples:
        """Every (motion, objective) it can serve once, with fixed draws: a per-objective val loss."""
        keys = [
            (row, o) for row in range(len(self.items)) for j, o in enumerate(self.objectives) if self.serves[row, j]
        ]
        return FixedExamples(keys, functools.partial(self._fixed_example, seed))

    def _fixed_example(self, seed: int, key: tuple[int, str]) -> Seq2SeqExample:
        row, objective = key
        return self.example(row, objective, example_rng(seed, 0, row, salt=1 + self.objectives.index(objective)))
