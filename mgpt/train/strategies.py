"""Lightning strategies whose checkpoints are sharded DCP folders (see mgpt.checkpoint.dcp).

Three strategies, one checkpoint format, so a run can move between them (and between world sizes)
on resume:
- `DCPSingleDeviceStrategy`: one process (CPU tests, one GPU);
- `DCPDDPStrategy`: data parallel (DDP), replicated weights, each rank writes part of the files;
- `DCPFSDPStrategy`: FSDP2 (`fully_shard`) applied from outside the model to the module classes
  named in config, sharded weights and optimizer state.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.strategies import DDPStrategy, ModelParallelStrategy, SingleDeviceStrategy
from torch.distributed.fsdp import fully_shard

from mgpt.checkpoint.dcp import load_sharded, save_sharded


class _DCPCheckpointing:
    """Mixin: save/load the whole Lightning checkpoint as a sharded DCP folder."""

    extra_checkpoint_files: dict[str, str] = {}  # noqa: RUF012 - each run assigns its own dict, none mutates this one
    # Resume checks every file's size against COMPLETE, and its SHA-256 unless this is off
    # (trainer.verify_checkpoint_sha256=false, for checkpoints too large to read twice).
    verify_checkpoint_sha256: bool = True

    @property
    def restore_checkpoint_after_setup(self) -> bool:
        # Optimizers must exist before their sharded state can be loaded into them.
        return True

    def save_checkpoint(self, checkpoint: dict[str, Any], filepath, storage_options: Any | None = None) -> None:
        path = Path(self.broadcast(str(filepath)))
        checkpoint = dict(checkpoint)
        checkpoint.pop("state_dict", None)
        checkpoint.pop("optimizer_states", None)
        optimizers = [getattr(o, "_optimizer", o) for o in self.optimizers]
        save_sharded(path, self.lightning_module, optimizers, checkpoint, self.extra_checkpoint_files)

    def load_checkpoint(self, checkpoint_path, weights_only: bool | None = None) -> dict[str, Any]:
        path = Path(self.broadcast(str(checkpoint_path)))
        optimizers = [getattr(o, "_optimizer", o) for o in self.optimizers]
        state = load_sharded(
            path,
            self.lightning_module,
            optimizers,
            strict=self.lightning_module.strict_loading,
            verify_sha256=self.verify_checkpoint_sha256,
        )
        # Lightning's restore code expects these keys; the tensors are already in place.
        state["state_dict"] = {}
        state["optimizer_states"] = [{} for _ in optimizers]
        return state

    def load_model_state_dict(self, checkpoint: Mapping[str, Any], strict: bool = True) -> None:
        pass  # done in load_checkpoint

    def load_optimizer_state_dict(self, checkpoint: Mapping[str, Any]) -> None:
        pass  # done in load_checkpoint

    def remove_checkpoint(self, filepath) -> None:
        if self.is_global_zero:
            shutil.rmtree(filepath, ignore_errors=True)


class DCPSingleDeviceStrategy(_DCPCheckpointing, SingleDeviceStrategy):
    pass


class DCPDDPStrategy(_DCPCheckpointing, DDPStrategy):
    pass


def _module_classes(names: list[str], root: torch.nn.Module) -> tuple[type, ...]:
    wanted = set(names)
    found = {type(m) for m in root.modules() if type(m).__name__ in wanted}
    missing = wanted - {c.__name__ for c in found}
    if missing:
        raise ValueError(f"fsdp: no module of class {sorted(missing)} in the model (check trainer.fsdp_wrap)")
    return tuple(found)


class DCPFSDPStrategy(_DCPCheckpointing, ModelParallelStrategy):
    """FSDP2 over all ranks (data_parallel_size = world, no tensor parallelism).

    Blocks named by class in `wrap` are sharded one by one (so only one block's full weights exist
    at a time), then the whole module, as the FSDP2 docs recommend.
    """

    def __init__(self, wrap: list[str] | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._wrap = list(wrap or [])

    def setup_environment(self) -> None:
        # Pure data parallelism: one mesh dimension spanning every rank of every node.
        self._data_parallel_size = self.num_nodes * self.num_processes
        self._tensor_parallel_size = 1
        super().setup_environment()

    def setup(self, trainer) -> None:
        module = self.lightning_module
        mesh = self.device_mesh["data_parallel"]
        for cls in _module_classes(self._wrap, module) if self._wrap else ():
            for sub in module.modules():
                if isinstance(sub, cls):
                    fully_shard(sub, mesh=mesh)
        fully_shard(module, mesh=mesh)
        # ModelParallelStrategy insists on a configure_model hook that applies parallelism; the
        # sharding above is that step, applied from outside the model.
        module.configure_model = lambda: None
        super().setup(trainer)
