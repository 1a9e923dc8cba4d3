"""The motion tokenizer's checkpoint format and its one loader (token shards, evaluation, export).

Stage vqvae writes `tokenizer.json` into every checkpoint folder (`<run>/checkpoints/step-XXXXXXXX/`)
next to the sharded weights: the VQ settings the weights were built with, the skeleton, the
normalisation statistics and the prefix of the weights' keys. With it the tokenizer is rebuilt
from the folder alone, in one process, without a trainer. A run folder is accepted too and means
its newest complete checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mgpt.checkpoint.dcp import read_tensors
from mgpt.checkpoint.digests import verify_checkpoint
from mgpt.checkpoint.folders import find_checkpoint
from mgpt.motion.normalizer import Normalizer
from mgpt.vq.config import as_vq_config
from mgpt.vq.model import MotionVQVAE

TOKENIZER_FILE = "tokenizer.json"
TOKENIZER_FORMAT = "mgpt-vq-tokenizer/1"
# The stage holds the tokenizer as `self.model`, so its keys in the checkpoint start with this.
WEIGHTS_PREFIX = "model."


class TokenizerLoadError(ValueError):
    """The folder is not a usable tokenizer checkpoint."""


def tokenizer_description(model: MotionVQVAE, normalizer: Normalizer, skeleton: str) -> dict[str, Any]:
    """The content of `tokenizer.json`: what rebuilds the tokenizer next to its weights."""
    return {
        "format": TOKENIZER_FORMAT,
        "vq": asdict(model.cfg),
        "skeleton": skeleton,
        "frames_per_code": model.frames_per_code,
        "weights_prefix": WEIGHTS_PREFIX,
        "normalizer": {"mean": normalizer.mean.tolist(), "std": normalizer.std.tolist(), "eps": normalizer.eps},
    }


def read_description(checkpoint: Path) -> dict[str, Any] | None:
    """The checkpoint's `tokenizer.json`, or None where there is none (checkpoints that predate it)."""
    path = Path(checkpoint) / TOKENIZER_FILE
    if not path.is_file():
        return None
    try:
        description = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise TokenizerLoadError(f"cannot read {path}: {err}") from None
    if not isinstance(description, dict) or description.get("format") != TOKENIZER_FORMAT:
        found = description.get("format") if isinstance(description, dict) else type(description).__name__
        raise TokenizerLoadError(f"{path}: format {found!r}, this code reads {TOKENIZER_FORMAT}")
    return description


def description_normalizer(description: dict[str, Any], where: Path) -> Normalizer:
    """The feature statistics recorded in a `tokenizer.json`."""
    try:
        stats = description["normalizer"]
        return Normalizer(np.asarray(stats["mean"]), np.asarray(stats["std"]), float(stats.get("eps", 1e-8)))
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise TokenizerLoadError(f"{where / TOKENIZER_FILE}: unusable statistics: {err!r}") from None


def tokenizer_model(checkpoint: Path, description: dict[str, Any]) -> MotionVQVAE:
    """The tokenizer a description's "vq" settings build, with the checkpoint's weights, in eval mode."""
    prefix = description.get("weights_prefix", WEIGHTS_PREFIX)
    try:
        model = MotionVQVAE(as_vq_config(description.get("vq") or {}))
    except (TypeError, ValueError) as err:
        raise TokenizerLoadError(f"{checkpoint}: tokenizer settings: {err}") from None
    own = {k[len(prefix) :]: v for k, v in read_tensors(checkpoint, "model").items() if k.startswith(prefix)}
    try:
        model.load_state_dict(own)
    except RuntimeError as err:
        raise TokenizerLoadError(f"{checkpoint}: the tokenizer weights do not fit its settings: {err}") from None
    if not model.quantizer.is_initialised:
        raise TokenizerLoadError(f"{checkpoint}: the codebook was never trained (checkpoint taken before step 1)")
    return model.eval()


def normalized_batch(features: list[np.ndarray], normalizer: Normalizer) -> tuple[torch.Tensor, torch.Tensor]:
    """Un-normalised (T_i, D) arrays -> the tokenizer's input: (B, T_max, D) normalised, zero-padded; (B,) lengths."""
    lengths = torch.tensor([len(f) for f in features], dtype=torch.long)
    batch = torch.zeros(len(features), int(lengths.max()), features[0].shape[1])
    for i, f in enumerate(features):
        batch[i, : len(f)] = torch.from_numpy(np.asarray(normalizer.normalize(f), dtype=np.float32))
    return batch, lengths


@dataclass
class LoadedTokenizer:
    model: MotionVQVAE  # in eval mode
    normalizer: Normalizer
    skeleton: str
    checkpoint: Path
    description: dict[str, Any]

    @property
    def frames_per_code(self) -> int:
        return self.model.frames_per_code

    @torch.no_grad()
    def encode_features(self, features: list[np.ndarray], device: str | torch.device = "cpu") -> list[np.ndarray]:
        """Un-normalised (T_i, D) feature arrays -> one int64 code array (T_i // f,) each."""
        batch, lengths = normalized_batch(features, self.normalizer)
        codes, code_lengths = self.model.encode(batch.to(device), lengths.to(device))
        return [codes[i, : int(n)].cpu().numpy() for i, n in enumerate(code_lengths)]


def resolve_checkpoint(path: str | Path) -> Path:
    """A complete checkpoint folder: `path` itself, or the newest one under <path>/checkpoints."""
    newest = find_checkpoint(path)
    if newest is None:
        raise TokenizerLoadError(
            f"{path} is neither a complete checkpoint folder (with a COMPLETE marker) nor a run "
            "folder with one under checkpoints/"
        )
    return newest


def load_tokenizer(path: str | Path, device: str | torch.device = "cpu", verify_sha256: bool = True) -> LoadedTokenizer:
    """The tokenizer of a checkpoint, verified against its COMPLETE marker before anything is read."""
    checkpoint = resolve_checkpoint(path)
    verify_checkpoint(checkpoint, sha256=verify_sha256)
    description = read_description(checkpoint)
    if description is None:
        raise TokenizerLoadError(f"{checkpoint} has no {TOKENIZER_FILE}: it was not written by stage=vqvae")
    model = tokenizer_model(checkpoint, description).to(device)
    normalizer = description_normalizer(description, checkpoint)
    return LoadedTokenizer(model, normalizer, str(description["skeleton"]), checkpoint, description)
