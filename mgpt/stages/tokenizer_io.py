"""Load a trained motion tokenizer from a `stage=vqvae` checkpoint folder (one process, no trainer).

A checkpoint folder (`<run>/checkpoints/step-XXXXXXXX/`) holds the sharded weights and the
`tokenizer.json` the task writes next to them (VQ settings, normalisation statistics, skeleton).
A run folder is accepted too and means its newest complete checkpoint.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mgpt.motion.normalizer import Normalizer
from mgpt.stages.vqvae import TOKENIZER_FILE, TOKENIZER_FORMAT
from mgpt.checkpoint.digests import verify_checkpoint
from mgpt.checkpoint.folders import find_checkpoint
from mgpt.train.checkpoint import load_model_weights
from mgpt.vq.model import MotionVQVAE


class TokenizerLoadError(ValueError):
    """The folder is not a usable tokenizer checkpoint."""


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
        lengths = torch.tensor([len(f) for f in features], dtype=torch.long)
        batch = torch.zeros(len(features), int(lengths.max()), self.model.cfg.feature_dim)
        for i, f in enumerate(features):
            batch[i, : len(f)] = torch.from_numpy(np.asarray(self.normalizer.normalize(f), dtype=np.float32))
        codes, code_lengths = self.model.encode(batch.to(device), lengths.to(device))
        return [codes[i, : int(n)].cpu().numpy() for i, n in enumerate(code_lengths)]


def resolve_checkpoint(path: str | Path) -> Path:
    """A complete checkpoint folder: `path` itself, or the newest one under <path>/checkpoints."""
    newest = find_checkpoint(path)
    if newest is None:
        raise TokenizerLoadError(f"{path} is neither a complete checkpoint folder (with a COMPLETE marker) nor a run "
                                 "folder with one under checkpoints/")
    return newest


def checkpoint_sha256(path: Path) -> str:
    """One hash over every file of the folder: relative name, size and bytes, in name order."""
    digest = hashlib.sha256()
    for file in sorted(p for p in path.rglob("*") if p.is_file()):
        rel = file.relative_to(path).as_posix().encode()
        digest.update(len(rel).to_bytes(8, "little") + rel + file.stat().st_size.to_bytes(8, "little"))
        with open(file, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def load_tokenizer(path: str | Path, device: str | torch.device = "cpu") -> LoadedTokenizer:
    """The tokenizer of a checkpoint, verified against its COMPLETE marker before anything is read."""
    checkpoint = resolve_checkpoint(path)
    verify_checkpoint(checkpoint)
    meta_path = checkpoint / TOKENIZER_FILE
    if not meta_path.is_file():
        raise TokenizerLoadError(f"{checkpoint} has no {TOKENIZER_FILE}: it was not written by stage=vqvae")
    try:
        description = json.loads(meta_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise TokenizerLoadError(f"{meta_path} is not valid JSON: {err}") from None
    if not isinstance(description, dict) or description.get("format") != TOKENIZER_FORMAT:
        found = description.get("format") if isinstance(description, dict) else type(description).__name__
        raise TokenizerLoadError(f"{meta_path}: format {found!r}, this code reads {TOKENIZER_FORMAT}")
    holder = torch.nn.Module()  # the task keeps the tokenizer as `self.model`: keys start with "model."
    holder.model = MotionVQVAE(description["vq"])
    load_model_weights(checkpoint, holder)
    model = holder.model.to(device).eval()
    if not model.quantizer.is_initialised:
        raise TokenizerLoadError(f"{checkpoint}: the codebook was never trained (checkpoint taken before step 1)")
    stats = description["normalizer"]
    normalizer = Normalizer(np.asarray(stats["mean"]), np.asarray(stats["std"]), float(stats["eps"]))
    return LoadedTokenizer(model, normalizer, str(description["skeleton"]), checkpoint, description)
