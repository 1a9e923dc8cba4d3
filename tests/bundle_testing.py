"""A tiny MotionGPT (random tokenizer and T5 weights) for the bundle and CLI tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from lm_testing import CODEBOOK, tiny_model, tiny_vocab

from mgpt.bundle.pipeline import MotionGPT
from mgpt.bundle.spec import BundleSpec
from mgpt.lm.config import DecodingConfig, LMConfig
from mgpt.lm.templates import task_names
from mgpt.motion.normalizer import Normalizer
from mgpt.vq import MotionVQVAE, vq_config_from_preset

FEATURE_DIM = 263


def tiny_vq_config(codebook_size: int = CODEBOOK):
    return vq_config_from_preset(
        "tiny", width=16, depth=1, code_dim=8, codebook_size=codebook_size, feature_dim=FEATURE_DIM
    )


def tiny_vq(seed: int = 0, codebook_size: int = CODEBOOK) -> MotionVQVAE:
    """Random weights; one training-mode pass seeds the codebook so that encode() works."""
    torch.manual_seed(seed)
    vq = MotionVQVAE(tiny_vq_config(codebook_size))
    vq.train()
    with torch.no_grad():
        vq(torch.randn(4, 32, FEATURE_DIM))
    return vq.eval()


def tiny_normalizer() -> Normalizer:
    rng = np.random.default_rng(0)
    return Normalizer(rng.normal(0.0, 0.1, FEATURE_DIM), rng.uniform(0.05, 0.2, FEATURE_DIM))


def tiny_spec(vq_cfg=None) -> BundleSpec:
    # Short answers keep the random model's generations fast.
    decoding = DecodingConfig(max_new_tokens=8, max_motion_codes=12)
    lm = LMConfig(preset="tiny", dropout_rate=0.0, decoding=decoding)
    return BundleSpec(
        feature_dim=FEATURE_DIM,
        codebook_size=CODEBOOK,
        tasks=task_names(),
        stage="instruct",
        vq=vq_cfg or tiny_vq_config(),
        lm=lm,
    )


def tiny_motiongpt(vocab=None) -> MotionGPT:
    vocab = vocab or tiny_vocab()
    return MotionGPT(tiny_vq(), tiny_model(vocab), vocab, tiny_normalizer(), tiny_spec()).to("cpu")


class TrainingModule(torch.nn.Module):
    """Stands in for the Lightning task modules, which hold their model as `self.model`."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model


def run_config(stage: str, shards: Path, vq_cfg, **overrides) -> str:
    """The resolved config.yaml a training run writes into its checkpoints."""
    from omegaconf import OmegaConf

    from mgpt.train.config import RunConfig

    cfg = OmegaConf.structured(RunConfig(stage=stage))
    cfg.data.shards = str(shards)
    cfg.model.vq = OmegaConf.structured(vq_cfg)
    cfg.model.lm = OmegaConf.structured(LMConfig(preset="tiny", dropout_rate=0.0))
    for key, value in overrides.items():
        OmegaConf.update(cfg, key, value)
    return OmegaConf.to_yaml(cfg, resolve=True)


def _save(run: Path, module: torch.nn.Module, step: int, files: dict[str, str]) -> None:
    from mgpt.checkpoint.dcp import save_sharded

    optimizer = torch.optim.AdamW(module.parameters())
    save_sharded(run / "checkpoints" / f"step-{step:08d}", module, [optimizer], {"global_step": step}, files)


def write_vq_run(
    root: Path,
    vq: MotionVQVAE,
    normalizer: Normalizer,
    tokenizer_json: bool = True,
    skeleton: str = "humanml3d",
    frames_per_code: int = 4,
) -> Path:
    """A tokenizer run folder holding `vq` as mgpt.train writes it (statistics in tokenizer.json,
    or, tokenizer_json=False, only in <root>/shards)."""
    from dataclasses import asdict

    shards = root / "shards"
    normalizer.save(shards)
    files = {"config.yaml": run_config("vqvae", shards, vq.cfg)}
    if tokenizer_json:
        files["tokenizer.json"] = json.dumps(
            {
                "format": "mgpt-vq-tokenizer/1",
                "vq": asdict(vq.cfg),
                "skeleton": skeleton,
                "frames_per_code": frames_per_code,
                "weights_prefix": "model.",
                "normalizer": {"mean": normalizer.mean.tolist(), "std": normalizer.std.tolist(), "eps": normalizer.eps},
            }
        )
    _save(root / "vq_run", TrainingModule(vq), 30, files)
    return root / "vq_run"


def write_training_checkpoints(root: Path, model: MotionGPT, tokenizer_json: bool = True) -> tuple[Path, Path]:
    """Sharded checkpoints of a tokenizer run and an instruct run holding `model`'s weights, as
    mgpt.train writes them: (lm_run_folder, vq_run_folder)."""
    from dataclasses import asdict

    from mgpt.lm.stage_vocab import vocab_files

    vq_run = write_vq_run(
        root, model.vq, model.normalizer, tokenizer_json, model.spec.skeleton, model.spec.frames_per_code
    )
    lm_run = root / "lm_run"
    config = run_config(
        "instruct",
        root / "tokens",
        model.vq.cfg,
        tokenizer_ckpt=str(vq_run),
        **{"model.lm.decoding": asdict(model.spec.lm.decoding)},
    )
    _save(lm_run, TrainingModule(model.lm), 50, {"config.yaml": config, **vocab_files(model.vocab)})
    return lm_run, vq_run


def random_features(frames: int = 40, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(0.0, 0.1, (frames, FEATURE_DIM)).astype(np.float32)
