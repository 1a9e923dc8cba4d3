"""From a decoded motion sample to a training example, and from examples to a padded batch.

Shared by the streaming loader (mgpt/data/loader.py) and the random-access view
(mgpt/data/random_access.py), so both give the same examples for the same (seed, epoch, sample).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from mgpt.data.schema import MotionSample
from mgpt.motion.normalizer import Normalizer


@dataclass
class ExampleSpec:
    """How an example is cut from a motion.

    window: random windows of this many frames (tokenizer stage); motions shorter than the window
        come whole and are padded (the mask says so). Captions are left empty in this mode.
    window None: whole motions with one caption picked at random; a caption that covers a
        sub-clip [start*fps, end*fps) crops the motion to it; longer than max_frames -> a random
        crop of max_frames.
    """

    window: int | None = None
    max_frames: int | None = None

    def __post_init__(self) -> None:
        if self.window is not None and self.window < 1:
            raise ValueError(f"window must be a positive number of frames, got {self.window}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"max_frames must be positive, got {self.max_frames}")


class Draws(Protocol):
    """What an example's cut needs of a random generator (a numpy Generator, or KeyedDraws)."""

    def random(self) -> float: ...


def keyed_bits(*key: int) -> int:
    """64 pseudo-random bits fixed by the integers of `key` alone: the BLAKE2b hash of them. About
    2 us, where seeding a numpy Generator (or SeedSequence) per item costs 20 to 25 us, which was
    the largest per-sample cost of the stage loaders once their reads got cheap."""
    return int.from_bytes(hashlib.blake2b(b",".join(b"%d" % k for k in key), digest_size=8).digest(), "little")


class KeyedDraws:
    """Uniform floats in [0, 1), the k-th one from 53 of the `keyed_bits` of (key, k): a stream
    fixed by its key alone."""

    def __init__(self, *key: int) -> None:
        self.key, self.drawn = key, 0

    def random(self) -> float:
        bits = keyed_bits(*self.key, self.drawn)
        self.drawn += 1
        return (bits >> 11) * 2.0**-53


def below(rng: Draws, n: int) -> int:
    """A uniform integer in [0, n): Generator.random() is ~3x cheaper per call than integers()."""
    return min(int(rng.random() * n), n - 1)


def make_example(sample: MotionSample, spec: ExampleSpec, rng: Draws, repeat: bool = False) -> dict[str, Any]:
    """{'id', 'features' (t, D) un-normalised view, 'caption', 'tokens', 'repeat'}.

    Features stay a view of the decoded sample; `collate_examples` normalises them straight into
    the batch tensor (one pass, no temporary array per sample).
    """
    feats = sample.features
    frames = feats.shape[0]
    caption, tokens = "", []
    if spec.window is not None:
        if frames > spec.window:
            start = below(rng, frames - spec.window + 1)
            feats = feats[start : start + spec.window]
    else:
        if sample.captions:
            cap = sample.captions[below(rng, len(sample.captions))]
            caption, tokens = cap.text, list(cap.tokens)
            if not cap.whole:
                first = min(int(cap.start * sample.meta.fps), frames - 1)
                stop = max(first + 1, min(int(cap.end * sample.meta.fps), frames))
                feats = feats[first:stop]
        if spec.max_frames is not None and feats.shape[0] > spec.max_frames:
            start = below(rng, feats.shape[0] - spec.max_frames + 1)
            feats = feats[start : start + spec.max_frames]
    return {"id": sample.meta.id, "features": feats, "caption": caption, "tokens": tokens, "repeat": repeat}


def float32_stats(normalizer: Normalizer) -> tuple[np.ndarray, np.ndarray]:
    """(mean, scale) in float32 exactly as Normalizer.normalize uses them on float32 input."""
    return normalizer.mean.astype(np.float32), np.maximum(normalizer.std, normalizer.eps).astype(np.float32)


def collate_examples(
    examples: list[dict[str, Any]], pad_to: int | None = None, stats: tuple[np.ndarray, np.ndarray] | None = None
) -> dict[str, Any]:
    """Pad to the longest example (or `pad_to`) and normalise with `stats` (from float32_stats;
    None = leave as is): features (B,T,D) float32 (zeros on padding), lengths (B,) int64, mask
    (B,T) bool (True on real frames), captions, tokens, ids, repeat (B,) bool (True where a rank
    re-reads a sample to even out counts; metrics can leave those out)."""
    if not examples:
        raise ValueError("cannot collate an empty batch")
    # Each example is written once, straight into the batch tensor (subtracting the mean on the
    # way: one pass over its frames), then the whole batch is divided by the scale in one
    # operation; padding is zeroed and stays zero (0 / scale). Copying examples into a block
    # first and normalising and padding it after took three more passes over the batch, and the
    # collate was then most of the window loader's time.
    sizes = [e["features"].shape[0] for e in examples]
    lengths = torch.tensor(sizes, dtype=torch.int64)
    width = max(max(sizes), pad_to or 0)
    dim = examples[0]["features"].shape[1]
    features = torch.empty(len(examples), width, dim, dtype=torch.float32)
    out = features.numpy()
    for row, (e, n) in enumerate(zip(examples, sizes)):
        # float32 first, so float64 input rounds exactly as Normalizer.normalize rounds float32 input
        frames = e["features"].astype(np.float32, casting="same_kind", copy=False)
        if stats is not None:
            np.subtract(frames, stats[0], out=out[row, :n])
        else:
            out[row, :n] = frames
        if n < width:
            out[row, n:] = 0.0
    if stats is not None:
        np.divide(out, stats[1], out=out)
    mask = torch.arange(width)[None, :] < lengths[:, None]
    return {
        "features": features,
        "lengths": lengths,
        "mask": mask,
        "captions": [e["caption"] for e in examples],
        "tokens": [e["tokens"] for e in examples],
        "ids": [e["id"] for e in examples],
        "repeat": torch.tensor([e["repeat"] for e in examples], dtype=torch.bool),
    }
