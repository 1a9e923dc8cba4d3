"""Caption lines and caption files in the HumanML3D text format, shared by every reader.

A line is `caption#tok/POS tok/POS ...#start#end` (start/end in seconds; 0#0 or NaN = whole
motion). Lines with only a caption, or `caption#tokens`, are accepted too (whole motion), so
hand-written sidecar files work.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from mgpt.data.records import Caption


class CaptionFormatError(ValueError):
    """A caption line whose times are not numbers or whose text is empty."""


def parse_caption_line(line: str) -> Caption:
    """Parse one caption line. Raises CaptionFormatError on a malformed line."""
    line = line.strip()
    parts = line.split("#")
    if len(parts) >= 4:
        # The caption itself may contain '#': the last three fields are tokens, start, end.
        text, tokens, start_s, end_s = "#".join(parts[:-3]), parts[-3], parts[-2], parts[-1]
        try:
            start, end = float(start_s), float(end_s)
        except ValueError:
            raise CaptionFormatError(f"start/end are not numbers in {line!r}") from None
    elif len(parts) == 2:
        text, tokens, start, end = parts[0], parts[1], 0.0, 0.0
    elif len(parts) == 1:
        text, tokens, start, end = parts[0], "", 0.0, 0.0
    else:
        raise CaptionFormatError(f"expected caption#tokens#start#end, got {line!r}")
    text = text.strip()
    if not text:
        raise CaptionFormatError(f"empty caption text in {line!r}")
    if not (math.isfinite(start) and math.isfinite(end)) or not end > start:
        start = end = 0.0  # NaN or 0#0 (or an empty span): the caption covers the whole motion
    if start < 0:
        raise CaptionFormatError(f"negative start time in {line!r}")
    return Caption(text=text, tokens=tokens.split(), start=start, end=end)


@dataclass
class CaptionFile:
    """What a caption file held: the captions, or the rejection reason when there are none.

    `bad_lines` lists malformed lines that were left out (kept so the reader can report them).
    """

    captions: list[Caption] = field(default_factory=list)
    reason: str | None = None  # None, "missing_text", "bad_encoding" or "empty_caption"
    detail: str = ""
    bad_lines: list[str] = field(default_factory=list)


def read_caption_file(path: str | Path) -> CaptionFile:
    """Read a caption file without raising: problems come back as a reason from REJECT_REASONS."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return CaptionFile(reason="missing_text", detail=f"no caption file {path}")
    except OSError as err:
        return CaptionFile(reason="missing_text", detail=f"cannot read {path}: {err}")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        return CaptionFile(reason="bad_encoding", detail=f"{path} is not UTF-8: {err}")
    out = CaptionFile()
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.captions.append(parse_caption_line(line))
        except CaptionFormatError as err:
            out.bad_lines.append(f"line {number}: {err}")
    if not out.captions:
        out.reason = "empty_caption"
        out.detail = f"{path} has no usable caption" + (f" ({'; '.join(out.bad_lines)})" if out.bad_lines else "")
    return out
