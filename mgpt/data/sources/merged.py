"""Several raw sources read as one stream, for one shard set (one Mean/Std over the merged train split).

Each source has a name (default: the last folder of its path); every item is tagged with it
(record meta['origin'], Rejected.origin), and with more than one source ids become
`<name>/<id>` so that two sources can never clash on an id.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mgpt.data.records import MotionRecord, Rejected
from mgpt.data.sources import Source, SourceConfigError, open_source


@dataclass
class SourceSpec:
    kind: str
    path: str
    options: dict[str, Any] = field(default_factory=dict)
    name: str = ""  # "" = the path's last folder name

    def resolved_name(self) -> str:
        return self.name or Path(self.path).resolve().name or self.kind


@dataclass
class MergedSources:
    """Iterate the opened sources in order; see the module docstring for ids and tags."""

    sources: list[tuple[str, Source]]

    @classmethod
    def open(cls, specs: list[SourceSpec]) -> MergedSources:
        if not specs:
            raise SourceConfigError("no source given")
        names = [spec.resolved_name() for spec in specs]
        clashes = sorted({n for n in names if names.count(n) > 1})
        if clashes:
            raise SourceConfigError(f"two sources are named {clashes}; give each a distinct name=... option")
        return cls([(name, open_source(spec.kind, path=spec.path, **spec.options)) for name, spec in zip(names, specs)])

    def __iter__(self) -> Iterator[MotionRecord | Rejected]:
        prefix = len(self.sources) > 1
        for name, source in self.sources:
            for item in source:
                new_id = f"{name}/{item.id}" if prefix else item.id
                if isinstance(item, MotionRecord):
                    meta = dict(item.meta, origin=name)
                    if prefix and "parent" in meta:
                        meta["parent"] = f"{name}/{meta['parent']}"
                    yield replace(item, id=new_id, meta=meta)
                else:
                    yield replace(item, id=new_id, origin=name)
