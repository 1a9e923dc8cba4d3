"""A 95 % interval for a share of hits when the items come in correlated groups.

The takes of one Bandai performance (a content x style pair, its windows, both sets) are captioned
alike: the three takes of one waving performance are right or wrong together. A binomial interval
over takes would treat them as independent and come out too narrow, so the interval resamples whole
groups (a cluster bootstrap: the share is sum(hits) / sum(items) over the drawn groups).
scipy.stats.bootstrap draws the groups (`paired=True` keeps each group's two counts together).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np
from scipy.stats import bootstrap


def share_interval_by_group(
    hits: Sequence[bool], groups: Sequence[Hashable], confidence: float = 0.95, resamples: int = 4000, seed: int = 0
) -> tuple[float, float] | None:
    """Percentile interval of the share of hits, resampling groups; None with fewer than two groups."""
    if len(hits) != len(groups):
        raise ValueError(f"{len(hits)} hits but {len(groups)} group keys")
    keys = sorted(set(groups), key=str)
    if len(keys) < 2:
        return None
    position = {key: i for i, key in enumerate(keys)}
    group_index = [position[group] for group in groups]
    named = np.bincount(group_index, weights=np.asarray(hits, dtype=float), minlength=len(keys))
    items = np.bincount(group_index, minlength=len(keys)).astype(float)
    if named.sum() in (0, items.sum()):
        share = float(named.sum() / items.sum())
        return share, share  # every draw gives the same share; bootstrap would warn on a degenerate sample
    result = bootstrap(
        (named, items),
        lambda n, k, axis=-1: n.sum(axis=axis) / k.sum(axis=axis),
        paired=True,
        vectorized=True,
        confidence_level=confidence,
        n_resamples=resamples,
        method="percentile",
        random_state=np.random.default_rng(seed),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)
