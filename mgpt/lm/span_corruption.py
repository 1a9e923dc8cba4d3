"""T5 span corruption over token-id sequences (motion codes, caption text, or both mixed).

A fraction `noise_density` of the tokens, in spans of mean length `mean_span_length`, is removed
from the input; each removed span is replaced by one sentinel (<extra_id_0>, <extra_id_1>, ... in
order). The target lists every sentinel followed by the span it replaced, then one closing
sentinel, as in T5. Inputs and targets carry no eos: the collator appends it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mgpt.lm.config import SpanCorruptionConfig


class SpanCorruptionError(ValueError):
    """A sequence that cannot be corrupted (too short, more spans than sentinels) or reconstructed."""


@dataclass
class CorruptedPair:
    inputs: list[int]
    targets: list[int]
    noise_mask: np.ndarray  # (L,) bool, True where the original token was dropped

    @property
    def num_spans(self) -> int:
        return int(np.count_nonzero(np.diff(np.concatenate([[0], self.noise_mask.astype(np.int8)])) == 1))


def _random_partition(total: int, parts: int, rng: np.random.Generator) -> list[int]:
    """`total` items split into `parts` non-empty runs, uniformly over compositions."""
    # Python lists, not arrays, past the draw: for a few dozen tokens each numpy call costs more
    # than the work (a third of a pre-training example's time went to them). The draws are
    # rng.choice's over 1..total-1 (drawn over 0..total-2, plus one).
    cuts = sorted((rng.choice(total - 1, size=parts - 1, replace=False) + 1).tolist()) if parts > 1 else []
    bounds = [0, *cuts, total]
    return [b - a for a, b in zip(bounds, bounds[1:])]


def noise_mask(length: int, cfg: SpanCorruptionConfig, rng: np.random.Generator) -> np.ndarray:
    """(length,) bool mask of noise tokens: round(length * density) tokens (at least 1, at most
    length - 1) in round(noise / mean_span_length) spans (at least 1), never starting at 0."""
    return np.array(_noise_flags(length, cfg, rng), dtype=bool)


def _noise_flags(length: int, cfg: SpanCorruptionConfig, rng: np.random.Generator) -> list[bool]:
    if length < 2:
        raise SpanCorruptionError(f"span corruption needs at least 2 tokens, got {length}")
    if not 0.0 < cfg.noise_density < 1.0 or cfg.mean_span_length < 1.0:
        raise SpanCorruptionError(
            "noise_density must be in (0, 1) and mean_span_length >= 1, "
            f"got {cfg.noise_density}, {cfg.mean_span_length}"
        )
    num_noise = int(min(max(round(length * cfg.noise_density), 1), length - 1))
    num_spans = max(1, int(round(num_noise / cfg.mean_span_length)))
    num_clean = length - num_noise
    num_spans = min(num_spans, num_noise, num_clean)
    noise_lengths = _random_partition(num_noise, num_spans, rng)
    clean_lengths = _random_partition(num_clean, num_spans, rng)
    # Interleave clean, noise, clean, noise, ...: the sequence always starts with clean tokens.
    flags: list[bool] = []
    for clean, noise in zip(clean_lengths, noise_lengths):
        flags += [False] * clean + [True] * noise
    # A random rotation moves the spans around so the end of the sequence can be clean too.
    shift = int(rng.integers(0, clean_lengths[0])) if clean_lengths[0] > 1 else 0
    return flags[shift:] + flags[:shift]


def corrupt(
    ids: Sequence[int],
    sentinel_ids: Sequence[int],
    cfg: SpanCorruptionConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> CorruptedPair:
    """Span-corrupt one sequence. `rng`: a numpy Generator or a seed (seeded, reproducible)."""
    cfg = cfg or SpanCorruptionConfig()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    tokens = [int(t) for t in ids]
    if not set(map(int, sentinel_ids)).isdisjoint(tokens):
        raise SpanCorruptionError("the sequence already contains sentinel ids")
    flags = _noise_flags(len(tokens), cfg, rng)
    starts = sum(1 for i, noisy in enumerate(flags) if noisy and (i == 0 or not flags[i - 1]))
    if starts + 1 > len(sentinel_ids):
        raise SpanCorruptionError(
            f"{starts} spans need {starts + 1} sentinels but only {len(sentinel_ids)} exist; shorten the sequence"
        )
    # Inputs: clean tokens, and each span's first position turned into its sentinel. Targets: the
    # noise tokens with each span's sentinel in front, then a closing sentinel.
    inputs: list[int] = []
    targets: list[int] = []
    span = 0
    for i, (token, noisy) in enumerate(zip(tokens, flags)):
        if not noisy:
            inputs.append(token)
            continue
        if i == 0 or not flags[i - 1]:
            sentinel = int(sentinel_ids[span])
            span += 1
            inputs.append(sentinel)
            targets.append(sentinel)
        targets.append(token)
    targets.append(int(sentinel_ids[span]))
    return CorruptedPair(inputs, targets, np.array(flags, dtype=bool))


def reconstruct(inputs: Sequence[int], targets: Sequence[int], sentinel_ids: Sequence[int]) -> list[int]:
    """The original sequence from a corrupted pair (the inverse of `corrupt`)."""
    order = {int(s): i for i, s in enumerate(sentinel_ids)}
    spans: dict[int, list[int]] = {}
    current: int | None = None
    for token in targets:
        token = int(token)
        if token in order:
            current = order[token]
            spans[current] = []
        elif current is None:
            raise SpanCorruptionError("targets must start with a sentinel")
        else:
            spans[current].append(token)
    out: list[int] = []
    for token in inputs:
        token = int(token)
        if token in order:
            if order[token] not in spans:
                raise SpanCorruptionError(f"sentinel {token} of the inputs is missing from the targets")
            out.extend(spans[order[token]])
        else:
            out.append(token)
    return out
