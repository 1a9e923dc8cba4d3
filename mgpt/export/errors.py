"""Exceptions of the export room (bad arguments or files), each with a readable message."""

from __future__ import annotations


class ExportError(ValueError):
    """An export request that cannot be honoured: unknown option, bad name, mismatched input."""
