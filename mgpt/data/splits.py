"""Splits by id for sources without split files: by ratio over a stable hash of a group key, or
from id lists.

Ratios: the group key of an id is the first match of `group_pattern` in it (its first capture
group when the pattern has one); the SHA-256 of the key, read as a number in [0, 1), picks the
split whose cumulative ratio first exceeds it. The split of a group depends on its key only, so
it never changes when files are added or removed, and every id of a group (the windows of one
take, every take of one performance) lands on the same side. The default pattern, everything
before the first '@' or '#', is the take's id without its window or caption-span suffix. An id
the pattern does not match is its own group (reported: `SplitTally.unmatched`).

Mirrors: HumanML3D names the mirrored copy of `<id>` `M<id>`, and sources that ship such copies
would otherwise hash them on their own, putting about a third of the held-out motions' mirrors on
another side (most of them in train). So the key is taken from the id with one leading `M` of its
last path component removed: a motion and its mirror always share a split. A take whose own name
starts with M is then grouped with the take named like it without the M, if there is one; that
couples two groups but never leaks, and it keeps a group's split independent of other files (which
"strip the M only when `<id>` exists" would not).

Lists: `{split: file}`, each file one id (or group key) per line; an id is looked up itself,
then by its group key. Ids in no list go to the default split; an id in two lists is an error.

A record whose reader gave it a split (HumanML3D and KIT split files) keeps it.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mgpt.data.records import MotionRecord, Rejected

DEFAULT_GROUP_PATTERN = r"^[^@#]+"
DEFAULT_SPLIT_NAMES = ("train", "val", "test")
_MIRROR_PREFIX = re.compile(r"(^|/)M(?=[^/]+$)")


class SplitRuleError(ValueError):
    """Split options that cannot work (bad ratios, bad pattern, unreadable or clashing lists)."""


def parse_ratios(text: str) -> tuple[float, ...]:
    """'0.8,0.1,0.1' -> (0.8, 0.1, 0.1); they must be non-negative and sum to 1."""
    try:
        ratios = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise SplitRuleError(f"split ratios must be numbers separated by commas, got {text!r}") from None
    check_ratios(ratios)
    return ratios


def check_ratios(ratios: tuple[float, ...]) -> None:
    if any(r < 0 for r in ratios) or abs(sum(ratios) - 1.0) > 1e-6:
        raise SplitRuleError(f"split ratios must be non-negative and sum to 1, got {list(ratios)}")


def hash_fraction(key: str) -> float:
    """A number in [0, 1) from the SHA-256 of `key` (the same on every machine and Python)."""
    return int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:8], "big") / 2.0**64


def unmirrored(sample_id: str) -> str:
    """The id without the `M` a mirrored copy's name starts with ('sub/M000001' -> 'sub/000001')."""
    return _MIRROR_PREFIX.sub(r"\1", sample_id, count=1)


@dataclass
class SplitTally:
    """What a rule did to the takes one build read: the group keys of each split, and the takes
    whose id the group pattern did not match (each its own group: a wrong --split-group shows up
    here). Counted as read, before the writer's checks: a group whose only take is quarantined
    still counts."""

    groups: dict[str, set[str]] = field(default_factory=dict)
    takes: set[str] = field(default_factory=set)
    unmatched: set[str] = field(default_factory=set)

    def describe(self) -> dict[str, Any]:
        return {
            "groups_read": {split: len(keys) for split, keys in sorted(self.groups.items())},
            "takes_read": len(self.takes),
            "takes_unmatched": len(self.unmatched),
        }


@dataclass
class SplitRule:
    ratios: tuple[float, ...] = ()  # empty = no ratio rule
    names: tuple[str, ...] = DEFAULT_SPLIT_NAMES
    group_pattern: str = DEFAULT_GROUP_PATTERN
    lists: dict[str, str] = field(default_factory=dict)  # split -> id list file
    default_split: str = "train"

    def __post_init__(self) -> None:
        if self.ratios:
            check_ratios(tuple(self.ratios))
        if self.ratios and self.lists:
            raise SplitRuleError("give split ratios or split lists, not both")
        if self.ratios and len(self.ratios) != len(self.names):
            raise SplitRuleError(
                f"{len(self.ratios)} split ratios for {len(self.names)} split names {list(self.names)}"
            )
        try:
            self._pattern = re.compile(self.group_pattern)
        except re.error as err:
            raise SplitRuleError(f"bad split group pattern {self.group_pattern!r}: {err}") from None
        self._listed = self._read_lists()

    @property
    def active(self) -> bool:
        return bool(self.ratios or self.lists)

    def group_of(self, sample_id: str) -> str:
        """The group key of an id (the id itself, less a mirror's M, when the pattern does not match)."""
        return self._group(sample_id)[0]

    def _group(self, sample_id: str) -> tuple[str, bool]:
        take = unmirrored(sample_id)
        match = self._pattern.search(take)
        if match is None:
            return take, False
        return (match.group(1) if self._pattern.groups else match.group(0)), True

    def split_of(self, sample_id: str) -> str:
        if self.lists:
            return self._listed.get(sample_id) or self._listed.get(self.group_of(sample_id)) or self.default_split
        if not self.ratios:
            return self.default_split
        point, edge = hash_fraction(self.group_of(sample_id)), 0.0
        for name, ratio in zip(self.names, self.ratios):
            edge += ratio
            if point < edge:
                return name
        return self.names[-1]  # rounding of the ratios' sum

    def describe(self, tally: SplitTally | None = None) -> dict[str, Any]:
        """What the manifest records about the rule (and, given, what it did in one build)."""
        done = tally.describe() if tally is not None else {}
        if self.lists:
            return {
                "rule": "lists",
                "lists": dict(self.lists),
                "group_pattern": self.group_pattern,
                "mirrors": "M<id> is grouped with <id>",
                "unlisted": self.default_split,
                **done,
            }
        if self.ratios:
            return {
                "rule": "hash",
                "ratios": dict(zip(self.names, self.ratios)),
                "group_pattern": self.group_pattern,
                "mirrors": "M<id> is grouped with <id>",
                "hash": "sha256(group key), first 8 bytes / 2**64",
                **done,
            }
        return {"rule": "source", "unsplit": self.default_split}

    def count(self, tally: SplitTally, take: str, split: str) -> None:
        """Record in `tally` that `take` (an id without window suffix) went to `split`, once."""
        if take in tally.takes:
            return
        key, matched = self._group(take)
        tally.groups.setdefault(split, set()).add(key)
        tally.takes.add(take)
        if not matched:
            tally.unmatched.add(take)

    def _read_lists(self) -> dict[str, str]:
        listed: dict[str, str] = {}
        for split, path in self.lists.items():
            try:
                lines = Path(path).read_text(encoding="utf-8").splitlines()
            except (OSError, UnicodeDecodeError) as err:
                raise SplitRuleError(f"cannot read split list {path}: {err}") from None
            for line in lines:
                key = line.strip()
                if key and listed.setdefault(key, split) != split:
                    raise SplitRuleError(f"{key!r} is listed in split {listed[key]!r} and in {split!r} ({path})")
        return listed


def assign_splits(
    items: Iterable[MotionRecord | Rejected], rule: SplitRule, tally: SplitTally | None = None
) -> Iterator[MotionRecord | Rejected]:
    """Items with the rule's split where their reader gave none; each take counted in `tally`."""
    for item in items:
        if item.split is not None or not rule.active:
            yield item
            continue
        take = (item.meta.get("parent") if isinstance(item, MotionRecord) else None) or item.id
        split = rule.split_of(take)
        if tally is not None and isinstance(item, MotionRecord):
            rule.count(tally, take, split)
        yield replace(item, split=split)
