"""Errors of the inference bundle and the `mgpt` command, each with a message a user can act on."""

from __future__ import annotations


class BundleError(ValueError):
    """A bundle folder or checkpoint that cannot be loaded, saved or exported (missing file,
    wrong format version, hash mismatch, inconsistent sizes)."""


class MotionInputError(ValueError):
    """A motion array or file the models cannot take: wrong shape, NaN, too short or too long,
    a skeleton other than the model's, an unreadable file."""


class RequestError(ValueError):
    """A request with values outside what the model serves: empty prompt, absurd duration,
    keep fraction outside (0, 0.5), an instruction without its motion."""
