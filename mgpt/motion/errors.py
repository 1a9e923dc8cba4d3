"""Exceptions raised by the motion room on bad input (never a silent NaN or a silent drop)."""

from __future__ import annotations


class MotionError(ValueError):
    """Base class of every motion-room error; a ValueError so generic callers can catch it."""


class UnknownSkeletonError(MotionError, KeyError):
    """A skeleton name that `get_skeleton` does not know."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0]) if self.args else ""


class MotionShapeError(MotionError):
    """An array whose shape does not fit the skeleton or the feature layout."""


class MotionValueError(MotionError):
    """An array with the right shape but unusable values (NaN/Inf, zero-length bones...)."""
