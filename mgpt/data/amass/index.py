"""HumanML3D's `index.csv` (source_path, start_frame, end_frame, new_name) and its caption lines."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from mgpt.motion.mirror import mirror_caption, mirror_tokens

from .body_model import AmassError
from .conventions import HUMANACT12

INDEX_COLUMNS = ("source_path", "start_frame", "end_frame", "new_name")


class IndexFileError(AmassError):
    """index.csv is missing, lacks a column or has a row that cannot be parsed."""


@dataclass(frozen=True)
class IndexEntry:
    source_path: str  # as listed, e.g. ./pose_data/KIT/3/kick_high_left02_poses.npy
    start_frame: int
    end_frame: int  # -1 = to the end
    motion_id: str  # new_name without .npy

    @property
    def rel_path(self) -> str:
        """The path below the AMASS (or HumanAct12) root, without extension: KIT/3/kick_high_left02_poses."""
        rel = self.source_path.replace("\\", "/").removeprefix("./").removeprefix("pose_data/")
        return rel.removesuffix(".npy").removesuffix(".npz")

    @property
    def subdataset(self) -> str:
        return self.rel_path.split("/", 1)[0]

    @property
    def is_humanact12(self) -> bool:
        return self.subdataset == HUMANACT12


def read_index(path: str | Path) -> list[IndexEntry]:
    path = Path(path)
    if not path.is_file():
        raise IndexFileError(f"index file {path} does not exist")
    entries = []
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        absent = [c for c in INDEX_COLUMNS if c not in (reader.fieldnames or [])]
        if absent:
            raise IndexFileError(f"{path} lacks column(s) {', '.join(absent)}; expected {','.join(INDEX_COLUMNS)}")
        for line, row in enumerate(reader, start=2):
            try:
                entries.append(
                    IndexEntry(
                        source_path=row["source_path"].strip(),
                        start_frame=int(row["start_frame"]),
                        end_frame=int(row["end_frame"]),
                        motion_id=row["new_name"].strip().removesuffix(".npy"),
                    )
                )
            except (TypeError, ValueError) as err:
                raise IndexFileError(f"{path}:{line}: cannot parse row {row} ({err})") from err
    return entries


def mirror_text_line(line: str) -> str:
    """A HumanML3D caption line `caption#word/POS ...#start#end` with left and right swapped.

    As the HumanML3D reader does, the last three fields are tokens, start and end, so a caption
    may itself contain '#'.
    """
    parts = line.split("#")
    if len(parts) >= 4:
        text, tokens, times = "#".join(parts[:-3]), [parts[-3]], parts[-2:]
    else:
        text, tokens, times = parts[0], parts[1:2], parts[2:]
    mirrored_tokens = [" ".join(mirror_tokens(t.split(" "))) for t in tokens]
    return "#".join([mirror_caption(text), *mirrored_tokens, *times])
