"""Motion tokenizer (VQ-VAE) settings. Presets in conf/model/vq/ only change these values."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class VQConfig:
    preset: str = "base"
    feature_dim: int = 263
    width: int = 512
    depth: int = 3  # residual blocks per level
    dilation_growth: int = 3
    down_t: int = 2  # stride-2 levels: temporal downsampling 2**down_t = 4
    codebook_size: int = 512
    code_dim: int = 512
    ema_decay: float = 0.99
    # Loss weights: smooth-L1 on features, root-relative joint positions, commitment.
    w_features: float = 1.0
    w_joints: float = 0.5
    w_commit: float = 0.02
