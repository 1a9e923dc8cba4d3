"""The hyperparameters every logger gets: the resolved run config plus the values derived from it
at start-up (the batch arithmetic, the world size, the code's git revision).

W&B gets them flattened with dots (`model.vq.codebook_size`), the key form its sweeps and run
table use for nested settings; CSV (`hparams.yaml`) and TensorBoard get the nested mapping
(TensorBoard's logger flattens it itself).
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from mgpt.train.batching import Batching

DERIVED = "derived"


def run_hyperparameters(cfg: DictConfig, batching: Batching, git_revision: str | None) -> dict[str, Any]:
    params = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    assert isinstance(params, dict)
    params[DERIVED] = {
        "global_batch": batching.global_batch,
        "per_device_batch": batching.micro_batch,
        "accumulate_grad_batches": batching.accumulate,
        "world_size": batching.world_size,
        "git_revision": git_revision,
    }
    return params


def flatten(params: dict[str, Any], prefix: str = "", sep: str = ".") -> dict[str, Any]:
    """{'model': {'vq': {'codebook_size': 512}}} -> {'model.vq.codebook_size': 512}; lists stay values."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{sep}{key}" if prefix else str(key)
        if isinstance(value, dict) and value:
            flat.update(flatten(value, name, sep))
        else:
            flat[name] = value
    return flat
