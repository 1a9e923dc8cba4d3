"""Progress of long loops (data jobs, evaluation): a tqdm bar on a terminal, periodic plain lines
otherwise.

tqdm redraws its bar with carriage returns and, for nested bars, cursor-movement escape codes;
in a log file (SLURM output, `> log 2>&1`) that is hundreds of garbled lines. When the stream is
not a terminal, `PlainProgress` prints one complete line every `MGPT_PROGRESS_EVERY_S` seconds
(default 30) and one at the end: `desc: 1,200/5,000 (24%) 41.3 it/s, elapsed 0:00:29, ETA 0:01:32`.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, Any

from tqdm.auto import tqdm

EVERY_S_ENV = "MGPT_PROGRESS_EVERY_S"


def is_terminal(stream: IO[str] | None = None) -> bool:
    stream = stream or sys.stderr
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty()) and os.environ.get("TERM") != "dumb"


def every_s() -> float:
    return float(os.environ.get(EVERY_S_ENV, "30"))


def clock(seconds: float) -> str:
    seconds = int(max(0.0, seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class PlainProgress:
    """tqdm's small interface (iterate, update, set_postfix, close) printing plain periodic lines."""

    def __init__(
        self,
        iterable: Iterable[Any] | None = None,
        total: int | None = None,
        desc: str = "",
        unit: str = "it",
        initial: int = 0,
        stream: IO[str] | None = None,
        every: float | None = None,
        leave: bool = True,
    ) -> None:
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        self.total, self.desc, self.unit = total, desc, unit
        self.n = self._start_n = initial
        self.stream = stream or sys.stderr
        self.every = every_s() if every is None else every
        self.started = self._last_print = time.monotonic()
        self.postfix: dict[str, Any] = {}
        self.closed = False
        # leave=False: no closing line for a loop that ended before its first periodic line.
        self.leave, self.printed = leave, False

    def line(self) -> str:
        elapsed = time.monotonic() - self.started
        done = self.n - self._start_n
        rate = done / elapsed if elapsed > 0 else 0.0
        count = (
            f"{self.n:,}"
            if self.total is None
            else f"{self.n:,}/{self.total:,} ({100 * self.n / max(1, self.total):.0f}%)"
        )
        text = f"{self.desc}: {count} {rate:.1f} {self.unit}/s, elapsed {clock(elapsed)}"
        if self.total is not None and rate > 0 and self.n < self.total:
            text += f", ETA {clock((self.total - self.n) / rate)}"
        if self.postfix:
            text += ", " + ", ".join(f"{k} {v}" for k, v in self.postfix.items())
        return text

    def _print(self) -> None:
        print(self.line(), file=self.stream, flush=True)
        self._last_print, self.printed = time.monotonic(), True

    def update(self, n: int = 1) -> None:
        self.update_to(self.n + n)

    def update_to(self, n: int) -> None:
        self.n = n
        if time.monotonic() - self._last_print >= self.every:
            self._print()

    def set_postfix(self, ordered_dict: dict[str, Any] | None = None, refresh: bool = True, **kwargs: Any) -> None:
        self.postfix = {**(ordered_dict or {}), **kwargs}

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            if self.leave or self.printed:
                self._print()

    def __iter__(self) -> Iterator[Any]:
        assert self.iterable is not None, "PlainProgress without an iterable cannot be iterated"
        for item in self.iterable:
            yield item
            self.update()
        self.close()

    def __enter__(self) -> PlainProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def quiet_library_bars() -> None:
    """transformers and huggingface_hub draw tqdm bars of their own (writing and loading weights,
    downloads); off a terminal they are turned off, as ours turn into plain lines."""
    if is_terminal():
        return
    from huggingface_hub.utils import disable_progress_bars  # heavy: this module is imported without them
    from transformers.utils import logging as transformers_logging  # heavy: as above

    disable_progress_bars()
    transformers_logging.disable_progress_bar()


class _Silent(PlainProgress):
    def _print(self) -> None:
        pass


def progress(
    iterable: Iterable[Any] | None = None,
    total: int | None = None,
    desc: str = "",
    unit: str = "it",
    disable: bool = False,
    leave: bool = True,
    initial: int = 0,
) -> Any:
    """A tqdm bar on a terminal (stderr), plain periodic lines when stderr is not one; `disable` silences it."""
    if disable:
        return _Silent(iterable, total=total, desc=desc, unit=unit, initial=initial)
    if is_terminal():
        return tqdm(iterable, total=total, desc=desc, unit=unit, leave=leave, initial=initial)
    return PlainProgress(iterable, total=total, desc=desc, unit=unit, initial=initial, leave=leave)
