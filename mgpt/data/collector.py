"""Python's garbage collector paused while a reader builds many small objects at once."""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def collector_paused() -> Iterator[None]:
    """No collections inside the block (they resume after it, as they were). Reading a split or
    an index makes a few container objects per sample, none of them garbage; with torch loaded
    each collection those allocations trigger walks every live object, and the collections cost
    more than the reading (docs/performance.md)."""
    collecting = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if collecting:
            gc.enable()
