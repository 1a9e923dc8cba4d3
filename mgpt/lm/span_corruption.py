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


def _random_partition(total: int, parts: int, rng: np.random.Generator) -> np.ndarray:
    """`total` items split into `parts` non-empty runs, uniformly over compositions."""
    cuts = np.sort(rng.choice(np.arange(1, total), size=parts - 1, replace=False)) if parts > 1 else np.zeros(0, int)
    bounds = np.concatenate([[0], cuts, [total]])
    return np.diff(bounds)


def noise_mask(length: int, cfg: SpanCorruptionConfig, rng: np.random.Generator) -> np.ndarray:
    """(length,) bool mask of noise tokens: round(length * density) tokens (at least 1, at most
    length - 1) in round(noise / mean_span_length) spans (at least 1), never starting at 0."""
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
    runs = np.stack([clean_lengths, noise_lengths], axis=1).reshape(-1)
    flags = np.tile([False, True], num_spans)
    mask = np.repeat(flags, runs)
    # A random rotation moves the spans around so the end of the sequence can be clean too.
    shift = int(rng.integers(0, clean_lengths[0])) if clean_lengths[0] > 1 else 0
    return np.roll(mask, -shift)


def corrupt(
    ids: Sequence[int],
    sentinel_ids: Sequence[int],
    cfg: SpanCorruptionConfig | None = None,
    rng: np.random.Generator | int | None = None,
) -> CorruptedPair:
    """Span-corrupt one sequence. `rng`: a numpy Generator or a seed (seeded, reproducible)."""
    cfg = cfg or SpanCorruptionConfig()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    arr = np.asarray(list(ids), dtype=np.int64)
    if not set(map(int, sentinel_ids)).isdisjoint(arr.tolist()):
        raise SpanCorruptionError("the sequence already contains sentinel ids")
    mask = noise_mask(len(arr), cfg, rng)
    starts = np.flatnonzero(mask & ~np.concatenate([[False], mask[:-1]]))
    if len(starts) + 1 > len(sentinel_ids):
        raise SpanCorruptionError(
            f"{len(starts)} spans need {len(starts) + 1} sentinels but only {len(sentinel_ids)} exist; "
            "shorten the sequence"
        )
    is_start = np.zeros(len(arr), dtype=bool)
    is_start[starts] = True
    span_sentinel = np.asarray(sentinel_ids, dtype=np.int64)[np.cumsum(is_start) - 1]
    # Inputs: clean tokens, and each span's first position turned into its sentinel.
    inputs = np.where(is_start, span_sentinel, arr)[~mask | is_start].tolist()
    # Targets: the noise tokens with each span's sentinel in front, then a closing sentinel.
    noise_index_of_start = (np.cumsum(mask) - 1)[starts]
    targets = np.insert(arr[mask], noise_index_of_start, span_sentinel[starts]).tolist()
    targets.append(int(sentinel_ids[len(starts)]))
    return CorruptedPair(inputs, targets, mask)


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
