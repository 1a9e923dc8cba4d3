"""Errors of the motion tokenizer: each names what was wrong with the input and how to fix it."""

from __future__ import annotations


class VQError(Exception):
    """Base class of the tokenizer's errors."""


class VQConfigError(VQError, ValueError):
    """A VQConfig value the model cannot be built from."""


class VQInputError(VQError, ValueError):
    """Features, masks, lengths or codes of the wrong shape, range or type."""


class VQStateError(VQError, RuntimeError):
    """The tokenizer is asked for something its current state cannot give (untrained codebook)."""
