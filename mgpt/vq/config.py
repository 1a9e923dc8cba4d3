"""Motion tokenizer (VQ-VAE) settings; the defaults are the paper's tokenizer.

Presets only change these values, each written once in its YAML file: architectures in
mgpt/conf/model/vq/ (`vq_config_from_preset` reads them), quantizer kinds and vocabulary sizes in
mgpt/conf/model/codes/, which combine with any architecture.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from mgpt.conf import preset_names, preset_values
from mgpt.vq.errors import VQConfigError

ACTIVATIONS = ("relu", "gelu", "silu")
NORMS = ("none", "layer")
CODEBOOK_INITS = ("kmeans++", "random")
RESET_POLICIES = ("random_latent", "none")
QUANTIZERS = ("ema", "fsq", "rvq")
_LIST_FIELDS = ("fsq_levels", "rvq_codebook_sizes")


@dataclass
class VQConfig:
    preset: str = "base"
    # Per-frame feature size of the data: 263 for HumanML3D, 251 for KIT-ML (set by the data).
    feature_dim: int = 263
    width: int = 512
    depth: int = 3  # residual blocks per level
    dilation_growth: int = 3  # dilations 1, 3, 9, ... inside a level
    down_t: int = 2  # stride-2 levels: temporal downsampling 2**down_t = 4
    # ema: one EMA codebook of codebook_size codes; fsq: finite scalar quantization with
    # fsq_levels; rvq: residual EMA codebooks of rvq_codebook_sizes. Whatever the kind, a time
    # step is one integer code in [0, codebook_size) (the LM's motion vocabulary), so fsq and rvq
    # need codebook_size == the product of their levels / layer sizes.
    quantizer: str = "ema"
    codebook_size: int = 512
    code_dim: int = 512
    # fsq: levels per scalar dimension (each >= 2); e.g. [8, 5, 5, 5] = 1,000 codes.
    fsq_levels: list[int] = field(default_factory=lambda: [8, 8, 8])
    # rvq: codes of each residual EMA layer, coarse first; e.g. [32, 16] = 512 joint codes.
    rvq_codebook_sizes: list[int] = field(default_factory=lambda: [32, 16])
    # rvq: chance that a training step quantises with only the first n layers (n uniform in
    # 1..layers-1), so the first layers learn to reconstruct on their own.
    rvq_dropout: float = 0.2
    # relu | gelu | silu; all map 0 to 0, which keeps padded frames at zero between layers.
    activation: str = "relu"
    # none | layer (LayerNorm over channels of each frame; per frame so padding cannot leak in).
    norm: str = "none"
    ema_decay: float = 0.99
    # Laplace smoothing of the EMA cluster sizes, so an empty cluster never divides by zero.
    ema_eps: float = 1e-5
    # kmeans++ (D^2 seeding on the first training batch's latents) | random (uniform pick).
    codebook_init: str = "kmeans++"
    # At most this many latents of the first batch take part in the k-means++ seeding (cost
    # grows as codebook_size * rows * code_dim).
    init_max_rows: int = 16384
    # random_latent: after each training update, codes whose EMA usage is below the threshold
    # are replaced by random latents of the current batch; none: never reset.
    reset_policy: str = "random_latent"
    dead_code_threshold: float = 1.0
    # Loss weights: smooth-L1 on features, root-relative joint positions, commitment.
    w_features: float = 1.0
    w_joints: float = 0.5
    w_commit: float = 0.02
    # Extra smooth-L1 on the root's angular velocity (feature dim 0). The heading is its running
    # sum, so an error there turns every later pose of a clip; in the features term it is one
    # dim of 263.
    w_heading: float = 0.0

    @property
    def frames_per_code(self) -> int:
        return 2**self.down_t


def vq_config_from_preset(name: str, **overrides: Any) -> VQConfig:
    """A VQConfig with the values of mgpt/conf/model/vq/<name>.yaml, then `overrides` (any VQConfig
    field) on top."""
    preset = preset_values("model/vq", name)
    if preset is None:
        raise VQConfigError(f"unknown VQ preset {name!r}; known presets: {preset_names('model/vq')}")
    return as_vq_config({**preset, "preset": name, **overrides})


def as_vq_config(cfg: VQConfig | Mapping[str, Any]) -> VQConfig:
    """Accept a VQConfig or a mapping (e.g. a Hydra DictConfig section) and validate it."""
    if not isinstance(cfg, VQConfig):
        known = {f.name for f in fields(VQConfig)}
        values = {str(k): v for k, v in dict(cfg).items()}
        unknown = sorted(set(values) - known)
        if unknown:
            raise VQConfigError(f"unknown VQConfig fields {unknown}; known: {sorted(known)}")
        for name in _LIST_FIELDS:  # a Hydra ListConfig would not serialise to JSON
            if name in values and values[name] is not None and not isinstance(values[name], (str, bytes)):
                values[name] = [int(v) for v in values[name]]
        cfg = VQConfig(**values)
    validate_vq_config(cfg)
    return cfg


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise VQConfigError(message)


def validate_vq_config(cfg: VQConfig) -> None:
    """Raise VQConfigError with a readable message for values the model cannot be built from.

    Checked here rather than in __post_init__ because Hydra merges YAML values into the
    structured config without calling __post_init__ again.
    """
    values = asdict(cfg)
    for name in ("feature_dim", "width", "depth", "codebook_size", "code_dim", "init_max_rows"):
        _require(values[name] >= 1, f"VQConfig.{name} must be >= 1, got {values[name]}")
    _require(cfg.down_t >= 0, f"VQConfig.down_t must be >= 0, got {cfg.down_t}")
    _require(cfg.dilation_growth >= 1, f"dilation_growth must be >= 1, got {cfg.dilation_growth}")
    _require(0.0 <= cfg.ema_decay < 1.0, f"ema_decay must be in [0, 1), got {cfg.ema_decay}")
    _require(cfg.ema_eps > 0.0, f"ema_eps must be > 0, got {cfg.ema_eps}")
    _require(cfg.dead_code_threshold >= 0.0, "dead_code_threshold must be >= 0")
    for name, allowed in (
        ("activation", ACTIVATIONS),
        ("norm", NORMS),
        ("codebook_init", CODEBOOK_INITS),
        ("reset_policy", RESET_POLICIES),
    ):
        _require(values[name] in allowed, f"VQConfig.{name}={values[name]!r}; use one of {allowed}")
    for name in ("w_features", "w_joints", "w_commit", "w_heading"):
        _require(values[name] >= 0.0, f"VQConfig.{name} must be >= 0, got {values[name]}")
    _require(cfg.quantizer in QUANTIZERS, f"VQConfig.quantizer={cfg.quantizer!r}; use one of {QUANTIZERS}")
    for name, minimum in (("fsq_levels", 2), ("rvq_codebook_sizes", 1)):
        sizes = values[name]
        _require(
            isinstance(sizes, list) and len(sizes) >= 1 and all(int(v) >= minimum for v in sizes),
            f"VQConfig.{name} must be a non-empty list of integers >= {minimum}, got {sizes}",
        )
    _require(0.0 <= cfg.rvq_dropout <= 1.0, f"rvq_dropout must be in [0, 1], got {cfg.rvq_dropout}")
    if cfg.quantizer in ("fsq", "rvq"):
        name = "fsq_levels" if cfg.quantizer == "fsq" else "rvq_codebook_sizes"
        product = math.prod(values[name])
        _require(
            product == cfg.codebook_size,
            f"quantizer={cfg.quantizer}: codebook_size ({cfg.codebook_size}) must equal the product of "
            f"{name} {values[name]} = {product} (one integer code per time step); pick a preset of "
            f"mgpt/conf/model/codes/ or set both",
        )
