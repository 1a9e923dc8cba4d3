"""Windowed import of uncut sources: a long take becomes fixed-length clips instead of a rejection.

Rule (feature frames at the stored rate, `window = round(window_seconds * fps)`, `stride =
round(stride_seconds * fps)`, stride defaulting to the window):

* a record of at most `window` frames is kept whole under its own id;
* a longer one becomes windows starting at frames 0, stride, 2*stride, ... while a full window
  fits; each is a sample `<id>@<start frame>` with the record's captions, meta['parent'] = <id>,
  meta['clip_frames'] = (start, end) in the parent and meta['window'] = True;
* the remainder, the next window cut at the end of the take, is kept as a shorter last sample
  when it holds at least `min_frames` frames; otherwise its frames are dropped and counted in
  the last window's meta['remainder_frames_dropped'] (the manifest sums them under 'windows').

Captions covering the whole take go to every window. A timed caption goes to each window it
overlaps, its span cut to the window and re-timed; when the cut covers the whole window the
caption becomes a whole-clip one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from mgpt.data.records import Caption, MotionRecord, Rejected
from mgpt.data.sources.common import SourceConfigError
from mgpt.motion.skeleton import HUMANML3D

WINDOW_SEPARATOR = "@"
# HumanML3D keeps motions of at most 199 frames at 20 fps: 9.6 s windows (192 frames, a multiple
# of the tokenizer's x4 downsampling) stay inside that limit.
DEFAULT_WINDOW_SECONDS = 9.6
DEFAULT_MIN_FRAMES = HUMANML3D.min_frames


@dataclass
class WindowRule:
    window_seconds: float | None = DEFAULT_WINDOW_SECONDS  # None = windowing off
    stride_seconds: float | None = None  # None = the window (no overlap)
    min_frames: int = DEFAULT_MIN_FRAMES  # shortest remainder kept as its own sample

    def frames(self, fps: float) -> tuple[int, int]:
        """(window, stride) in frames at `fps`."""
        assert self.window_seconds is not None
        window = int(round(self.window_seconds * fps))
        stride = int(round((self.stride_seconds or self.window_seconds) * fps))
        return window, stride

    def check(self) -> None:
        """SourceConfigError for values no take can be cut with."""
        if self.window_seconds is None:
            if self.stride_seconds is not None:
                raise SourceConfigError("stride_seconds needs window_seconds (windowing is off)")
            return
        if not self.window_seconds > 0 or (self.stride_seconds is not None and not self.stride_seconds > 0):
            raise SourceConfigError(
                f"window_seconds and stride_seconds must be positive, got {self.window_seconds} / {self.stride_seconds}"
            )
        if self.stride_seconds is not None and self.stride_seconds > self.window_seconds:
            raise SourceConfigError(
                f"stride_seconds {self.stride_seconds} > window_seconds {self.window_seconds} would skip frames"
            )


def window_spans(num_frames: int, window: int, stride: int, min_frames: int) -> tuple[list[tuple[int, int]], int]:
    """[(start, end), ...] frame spans of a take of `num_frames`, and the frames dropped at its end."""
    if num_frames <= window:
        return [(0, num_frames)], 0
    starts = list(range(0, num_frames - window + 1, stride))
    spans = [(s, s + window) for s in starts]
    tail_start = starts[-1] + stride
    if tail_start >= num_frames:
        return spans, 0
    if num_frames - tail_start >= min_frames:
        return spans + [(tail_start, num_frames)], 0
    return spans, num_frames - max(tail_start, spans[-1][1])


def _window_captions(captions: list[Caption], start_s: float, end_s: float) -> list[Caption]:
    out = []
    for cap in captions:
        if cap.whole:
            out.append(cap)
            continue
        lo, hi = max(cap.start, start_s), min(cap.end, end_s)
        if hi <= lo:
            continue
        if lo <= start_s and hi >= end_s:
            out.append(Caption(text=cap.text, tokens=list(cap.tokens)))
        else:
            out.append(Caption(text=cap.text, tokens=list(cap.tokens), start=lo - start_s, end=hi - start_s))
    return out


def cut_windows(record: MotionRecord, rule: WindowRule) -> list[MotionRecord]:
    """The record itself, or its windows under `rule` (see the module docstring)."""
    if rule.window_seconds is None:
        return [record]
    window, stride = rule.frames(record.fps)
    spans, dropped = window_spans(record.num_frames, window, stride, rule.min_frames)
    if len(spans) == 1 and spans[0] == (0, record.num_frames):
        return [record]
    out = []
    for number, (first, last) in enumerate(spans):
        meta = dict(record.meta, parent=record.id, clip_frames=(first, last), window=True)
        if dropped and number == len(spans) - 1:
            meta["remainder_frames_dropped"] = dropped
        out.append(
            replace(
                record,
                id=f"{record.id}{WINDOW_SEPARATOR}{first}",
                features=None if record.features is None else record.features[first:last],
                joints=None if record.joints is None else record.joints[first:last],
                captions=_window_captions(record.captions, first / record.fps, last / record.fps),
                meta=meta,
            )
        )
    return out


def windowed(items: list[MotionRecord | Rejected], rule: WindowRule) -> list[MotionRecord | Rejected]:
    """cut_windows over a reader's records; rejections pass through."""
    out: list[MotionRecord | Rejected] = []
    for item in items:
        out.extend(cut_windows(item, rule) if isinstance(item, MotionRecord) else [item])
    return out


def window_rule(opts) -> WindowRule:
    """The checked WindowRule of a reader's options (window_seconds, stride_seconds, window_min_frames)."""
    rule = WindowRule(opts.window_seconds, opts.stride_seconds, opts.window_min_frames)
    rule.check()
    return rule
