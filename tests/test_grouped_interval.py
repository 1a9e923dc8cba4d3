"""The group-resampling interval of a share: contains the share, widens when groups move together."""

from __future__ import annotations

import pytest

from mgpt.eval.grouped_interval import share_interval_by_group


def test_interval_contains_the_share_and_is_reproducible():
    hits = [True, True, False, True, False, True, True, True, False, True] * 3
    groups = list(range(30))
    low, high = share_interval_by_group(hits, groups)
    assert low < sum(hits) / len(hits) < high
    assert (low, high) == share_interval_by_group(hits, groups)


def test_correlated_groups_give_a_wider_interval_than_independent_items():
    # 10 groups of 4 items, each group all right or all wrong: 40 items carry 10 groups' evidence.
    hits = [g < 7 for g in range(10) for _ in range(4)]
    grouped = share_interval_by_group(hits, [g for g in range(10) for _ in range(4)])
    independent = share_interval_by_group(hits, list(range(40)))
    assert grouped[1] - grouped[0] > 1.5 * (independent[1] - independent[0])


def test_degenerate_cases():
    assert share_interval_by_group([True, True, True], ["a", "b", "b"]) == (1.0, 1.0)
    assert share_interval_by_group([True, False], ["a", "a"]) is None
    with pytest.raises(ValueError, match="2 hits but 1 group"):
        share_interval_by_group([True, False], ["a"])
