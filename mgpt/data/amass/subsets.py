"""Own subsets: every AMASS `.npz` under a folder as whole sequences or fixed-length windows,
with captions from a user CSV/JSON (e.g. KIT-ML's annotations.json) cut to each clip.

Captions are written in HumanML3D's line format `text#tokens#start#end` with no POS tokens;
start/end are seconds within the clip, `0.0#0.0` when the caption covers the whole clip.
"""

from __future__ import annotations

import csv
import json
import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgpt.data.sources.windows import WINDOW_SEPARATOR, window_spans

from .body_model import AmassError
from .engine import BuildUnit, ClipSpec, unit_key
from .reader import amass_stride, iter_amass_files

# A caption goes with a window when the overlap covers at least this share of the caption's
# segment or of the window (a whole-sequence caption fits every window; a short action fits the
# windows that hold most of it).
MIN_CAPTION_OVERLAP = 0.5


class CaptionFileError(AmassError):
    """The captions file cannot be read or lacks the fields it needs."""


@dataclass(frozen=True)
class SegmentCaption:
    text: str
    start: float | None  # seconds in the AMASS sequence; None = the whole sequence
    end: float | None
    key: str = ""  # the annotation file's id of the motion (KIT-ML "00001"), if any


def _rel_key(path: str) -> str:
    return path.replace("\\", "/").removeprefix("./").removesuffix(".npz").removesuffix(".npy")


def _time(value) -> float | None:
    if value in (None, ""):
        return None
    number = float(value)
    return None if math.isnan(number) else number


def read_captions(path: str | Path) -> dict[str, list[SegmentCaption]]:
    """AMASS-relative path (no extension) -> its captions, from JSON or CSV.

    JSON: {id: {"path": ..., "annotations": [{"text", "start", "end"}, ...]}} (KIT-ML) or a list
    of {"path", "text", "start"?, "end"?}. CSV: columns path,text[,start,end] (seconds).
    """
    path = Path(path)
    if not path.is_file():
        raise CaptionFileError(f"captions file {path} does not exist")
    captions: dict[str, list[SegmentCaption]] = {}

    def add(rel: str, text: str, start, end, key: str = "") -> None:
        if not str(text).strip():
            return
        captions.setdefault(_rel_key(rel), []).append(SegmentCaption(str(text).strip(), _time(start), _time(end), key))

    try:
        if path.suffix.lower() == ".json":
            data = json.loads(path.read_text(encoding="utf-8"))
            if isinstance(data, dict):
                for key, item in data.items():
                    for note in item.get("annotations", []):
                        add(item["path"], note["text"], note.get("start"), note.get("end"), key)
            else:
                for item in data:
                    add(item["path"], item["text"], item.get("start"), item.get("end"), item.get("id", ""))
        else:
            with open(path, newline="", encoding="utf-8") as handle:
                for row in csv.DictReader(handle):
                    add(row["path"], row["text"], row.get("start"), row.get("end"), row.get("id") or "")
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise CaptionFileError(
            f"{path}: cannot read captions ({type(err).__name__}: {err}); see read_captions for the fields"
        ) from err
    return captions


def frames_at_fps(path: Path, fps: int = 20) -> int | None:
    """Frame count after AMASS downsampling, read from the npz headers only (None if not possible)."""
    try:
        with zipfile.ZipFile(path) as archive, archive.open("poses.npy") as handle:
            version = np.lib.format.read_magic(handle)
            reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape = reader(handle)[0]
        with np.load(path, allow_pickle=False) as npz:
            rate = float(np.asarray(npz["mocap_framerate"]).reshape(-1)[0])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    stride = amass_stride(rate, fps)
    return math.ceil(shape[0] / stride) if stride >= 1 else None


def caption_lines(
    captions: list[SegmentCaption], clip_start: float, clip_end: float, tolerance: float = 0.05
) -> list[str]:
    """HumanML3D caption lines for the clip [clip_start, clip_end) seconds of the sequence.

    A caption within `tolerance` seconds (one frame at 20 fps) of both clip ends covers the whole clip.
    """
    lines = []
    length = clip_end - clip_start
    for caption in captions:
        start = clip_start if caption.start is None else caption.start
        end = clip_end if caption.end is None else caption.end
        overlap = min(end, clip_end) - max(start, clip_start)
        if overlap <= 0 or overlap < MIN_CAPTION_OVERLAP * min(max(end - start, 1e-9), length):
            continue
        local_start, local_end = max(start, clip_start) - clip_start, min(end, clip_end) - clip_start
        whole = local_start <= tolerance and local_end >= length - tolerance
        local = (0.0, 0.0) if whole else (round(local_start, 3), round(local_end, 3))
        lines.append(f"{caption.text}##{local[0]}#{local[1]}")
    return lines


def clip_id(rel: str, captions: list[SegmentCaption]) -> str:
    """The annotation file's id when it has one, else the path with separators made safe."""
    keys = sorted({c.key for c in captions if c.key})
    return keys[0] if keys else re.sub(r"[^A-Za-z0-9_.-]+", "__", rel)


def window_frames(cfg) -> tuple[int, int]:
    """(window, stride) in frames from cfg.window_seconds / cfg.stride_seconds (stride defaults to the window)."""
    window = int(round(cfg.window_seconds * cfg.fps))
    return window, int(round((cfg.stride_seconds or cfg.window_seconds) * cfg.fps))


def units_from_folder(cfg) -> tuple[list[BuildUnit], int]:
    """One unit per `.npz` under cfg.amass (the whole sequence, or windows of cfg.window_seconds),
    and the number of captioned sequences of cfg.captions that the folder lacks.

    Windows follow the rule of every uncut source (mgpt/data/sources/windows.py, here in joint
    frames at cfg.fps): a sequence of at most one window stays whole under its id, a longer one
    becomes `<id>@<start frame>` windows every stride, and the remainder is kept as a shorter
    last window when it holds at least cfg.min_frames frames.
    """
    root = Path(cfg.amass)
    captions = read_captions(cfg.captions) if cfg.captions else {}
    units = []
    for path in iter_amass_files(root):
        rel = _rel_key(path.relative_to(root).as_posix())
        notes = captions.get(rel, [])
        base = clip_id(rel, notes)
        frames = frames_at_fps(path, cfg.fps)
        if cfg.window_seconds is None or frames is None:  # unreadable files get one clip, rejected later
            end = frames / cfg.fps if frames else 0.0
            clips = [ClipSpec(base, 0, -1, caption_lines(notes, 0.0, end) or None)]
        else:
            window, stride = window_frames(cfg)
            spans, _ = window_spans(frames, window, stride, cfg.min_frames)
            whole = spans == [(0, frames)]
            clips = []
            for start, end in spans:
                lines = caption_lines(notes, start / cfg.fps, end / cfg.fps)
                name = base if whole else f"{base}{WINDOW_SEPARATOR}{start}"
                clips.append(ClipSpec(name, start, -1 if whole else end, lines or None))
        units.append(BuildUnit(unit_key(rel), rel, rel.split("/", 1)[0], str(path), "amass", clips))
    present = {u.source for u in units}
    return units, sum(1 for rel in captions if rel not in present)
