"""Readers of raw motion sources, behind one small interface.

    source = open_source("humanml3d", path="/data/HumanML3D", split="train")
    for item in source:            # MotionRecord or Rejected, never an exception per item
        ...

Kinds: "humanml3d", "kit" (the same folder layout, KIT skeleton), "kitml_json" (annotations
JSON + joint arrays), "joints" (AMASS-style joint arrays), "bvh" (BVH folders through a joint
map). Options are the fields of each kind's options dataclass; unknown or bad options raise
SourceConfigError before any item is read. Problems with single items become `Rejected`.
The uncut kinds (kitml_json, joints, bvh) cut long takes into windows (sources/windows.py);
several sources are read as one stream with sources/merged.py.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from mgpt.data.records import MotionRecord, Rejected
from mgpt.data.sources import bvh, humanml3d, joint_arrays, kitml_json
from mgpt.data.sources.captions import CaptionFormatError, parse_caption_line, read_caption_file
from mgpt.data.sources.common import SourceConfigError

_KINDS: dict[str, tuple[type, Callable[[Any], Iterator[MotionRecord | Rejected]], dict[str, Any]]] = {
    "humanml3d": (humanml3d.HumanML3DOptions, humanml3d.iter_records, {}),
    "kit": (humanml3d.HumanML3DOptions, humanml3d.iter_records, {"skeleton": "kit"}),
    "kitml_json": (kitml_json.KitJsonOptions, kitml_json.iter_records, {}),
    "joints": (joint_arrays.JointArrayOptions, joint_arrays.iter_records, {}),
    "bvh": (bvh.BvhOptions, bvh.iter_records, {}),
}

SOURCE_KINDS = tuple(_KINDS)


@dataclass
class Source:
    """An opened source: iterate it (again and again) for its records and rejections."""

    kind: str
    options: Any
    _reader: Callable[[Any], Iterator[MotionRecord | Rejected]]

    def __iter__(self) -> Iterator[MotionRecord | Rejected]:
        return self._reader(self.options)


def source_options(kind: str, **options: Any):
    """The typed options object of a kind, with the kind's defaults and `options` applied."""
    if kind not in _KINDS:
        raise SourceConfigError(f"unknown source kind {kind!r}; known: {', '.join(SOURCE_KINDS)}")
    cls, _, preset = _KINDS[kind]
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - fields)
    if unknown:
        raise SourceConfigError(f"source {kind!r} has no option(s) {unknown}; it takes {sorted(fields)}")
    return cls(**{**preset, **options})


def open_source(kind: str, **options: Any) -> Source:
    """Open a raw source by kind, e.g. open_source("bvh", path=..., rig="bandai_namco")."""
    opts = source_options(kind, **options)
    if not getattr(opts, "path", ""):
        raise SourceConfigError(f"source {kind!r} needs a path")
    return Source(kind=kind, options=opts, _reader=_KINDS[kind][1])


def iter_records(kind: str, **options: Any) -> Iterator[MotionRecord | Rejected]:
    """Shorthand for iter(open_source(kind, **options))."""
    return iter(open_source(kind, **options))


__all__ = [
    "SOURCE_KINDS",
    "CaptionFormatError",
    "Source",
    "SourceConfigError",
    "iter_records",
    "open_source",
    "parse_caption_line",
    "read_caption_file",
    "source_options",
]
