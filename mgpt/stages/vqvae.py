"""Stage `vqvae`: train the motion tokenizer on random windows, validate on whole motions.

    mgpt-train stage=vqvae model/vq=base data.shards=data/humanml3d/shards

Training: windows of `data.window` frames (normalised with the shard set's statistics), AdamW with
warmup + cosine per step (mgpt/stages/optim.py), loss weights from `model.vq`.

Validation (every `trainer.val_every_steps`, plus once after the first optimizer step as the
baseline of the curve, plus once at the last step when the schedule would not validate there):
MPJPE, PA-MPJPE and ACCL in mm on the joints recovered from the features, codebook perplexity and
used codes over the whole validation set, logged as `val/<name>`; a code-usage histogram and a
film strip of a reconstructed motion are saved under `<run>/media/` and sent to TensorBoard / W&B
when those loggers are active.

Every checkpoint folder also gets `tokenizer.json` (the VQ settings the weights were built with,
the normalisation statistics and the skeleton), so the tokenizer can be rebuilt from the folder
alone (mgpt/vq/checkpoint.py).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import lightning as L
import matplotlib.image
import torch
from lightning.pytorch.loggers import TensorBoardLogger, WandbLogger
from omegaconf import OmegaConf

from mgpt.data.datamodule import StageDataModule, resolve_path
from mgpt.data.loader import ShardSet
from mgpt.motion.normalizer import Normalizer
from mgpt.stages.optim import build_optimizer_and_schedule, decay_groups
from mgpt.stages.step_logging import writes_step_logs
from mgpt.stages.vqvae_data import tokenizer_datamodule
from mgpt.stages.vqvae_eval import ReconstructionMetrics, save_code_histogram, save_reconstruction
from mgpt.vq.checkpoint import TOKENIZER_FILE, tokenizer_description
from mgpt.vq.model import MotionVQVAE


class VQVAETask(L.LightningModule):
    def __init__(
        self,
        model: MotionVQVAE,
        optim: Any,
        max_steps: int,
        normalizer: Normalizer,
        skeleton: str,
        val_every_steps: int,
        save_media: bool = True,
    ) -> None:
        super().__init__()
        self.model = model
        self.optim_cfg = optim
        self.max_steps = int(max_steps)
        self.val_every_steps = int(val_every_steps)
        self.normalizer, self.skeleton, self.save_media = normalizer, skeleton, save_media
        self.val_metrics = ReconstructionMetrics(normalizer, skeleton, model.codebook_size)
        self._example: tuple[torch.Tensor, torch.Tensor, str] | None = None
        self._last_validated_step = -1
        self._extra_passes_done: set[int] = set()
        self._fresh_run = True

    # ------------------------------------------------------------------ setup and optimisation

    def setup(self, stage: str) -> None:
        strategy = self.trainer.strategy
        extra = dict(getattr(strategy, "extra_checkpoint_files", {}) or {})
        description = tokenizer_description(self.model, self.normalizer, self.skeleton)
        strategy.extra_checkpoint_files = {**extra, TOKENIZER_FILE: json.dumps(description, indent=1) + "\n"}

    def configure_optimizers(self) -> dict[str, Any]:
        groups = decay_groups(self.model, float(self.optim_cfg.weight_decay))
        return build_optimizer_and_schedule(groups, self.optim_cfg, self.max_steps)

    # ------------------------------------------------------------------ training

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        _, out = self.model(batch["features"], batch["mask"])
        size = int(batch["features"].shape[0])
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=size)
        if not writes_step_logs(self.trainer):
            return out["loss"]
        for name in ("loss_features", "loss_joints", "loss_heading", "loss_commit", "perplexity"):
            self.log(f"train/{name}", out[name], batch_size=size)
        for name in ("used_codes", "active_codes", "reset_codes"):
            self.log(f"train/{name}", out[name].float(), batch_size=size)
        return out["loss"]

    def on_train_start(self) -> None:
        self._fresh_run = self.trainer.global_step == 0

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        """Extra validation passes: after step 1 (the starting point of the curve, with the codebook
        seeded) and at the last step when the schedule's validation would not fall on it."""
        step = self.trainer.global_step
        first = step == 1 and self._fresh_run
        last = step >= self.max_steps and step % max(1, self.val_every_steps) != 0
        if (first or last) and step not in self._extra_passes_done and step != self._last_validated_step:
            self._extra_passes_done.add(step)
            self._validate_now()

    # ------------------------------------------------------------------ validation

    def on_validation_epoch_start(self) -> None:
        self.val_metrics.reset()
        self._example = None

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._validation_update(batch)

    def on_validation_epoch_end(self) -> None:
        if self.trainer.sanity_checking:  # the codebook is not seeded yet: numbers would mean nothing
            self.val_metrics.reset()
            return
        self._finish_validation()

    def _validation_update(self, batch: dict[str, Any]) -> None:
        features = batch["features"]
        recon, out = self.model(features, batch["mask"])
        lengths = out["mask"].sum(1)
        target = features[:, : recon.shape[1]]
        self.val_metrics.update(recon, target, lengths, out["indices"])
        if self._example is None:
            n = int(lengths[0])
            self._example = (target[0, :n].detach().cpu(), recon[0, :n].detach().cpu(), str(batch["ids"][0]))

    def _validate_now(self) -> None:
        """A full validation pass outside Lightning's schedule (same data, metrics and logging)."""
        datamodule = self.trainer.datamodule
        was_training = self.model.training
        self.model.eval()
        self.on_validation_epoch_start()
        with torch.no_grad():
            for batch in datamodule.val_dataloader():
                batch = {k: v.to(self.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
                self._validation_update(batch)
        self._finish_validation(scheduled=False)
        self.model.train(was_training)

    def _finish_validation(self, scheduled: bool = True) -> None:
        values = self.val_metrics.compute()  # reduced over ranks by torchmetrics
        if scheduled:
            for name, value in values.items():
                self.log(f"val/{name}", value.to(self.device), prog_bar=name == "mpjpe", sync_dist=False)
        else:
            # Outside the validation loop self.log would tie the values to the training log cadence
            # and repeat them; write them at this step and make them the run's current values.
            metrics = {f"val/{name}": float(value) for name, value in values.items()}
            # Lightning's own logs count steps from 0 (the batch that made global step n is n - 1).
            for logger in self.loggers:
                logger.log_metrics(metrics, step=max(0, self.trainer.global_step - 1))
            self.trainer.callback_metrics.update(
                {k: v.detach().cpu() for k, v in zip(metrics, values.values(), strict=True)}
            )
        self._last_validated_step = self.trainer.global_step
        if self.save_media and self.trainer.is_global_zero:
            self._write_media(values)
        self.val_metrics.reset()

    # ------------------------------------------------------------------ pictures

    def _write_media(self, values: dict[str, torch.Tensor]) -> None:
        step = self.trainer.global_step
        folder = Path(self.trainer.default_root_dir) / "media"
        folder.mkdir(parents=True, exist_ok=True)
        title = (
            f"step {step}: {int(values['used_codes'])}/{self.model.codebook_size} codes used, "
            f"perplexity {float(values['perplexity']):.1f}"
        )
        pictures = {
            "val/code_usage": save_code_histogram(
                self.val_metrics.last_code_counts, folder / f"step-{step:08d}_code_usage.png", title
            )
        }
        if self._example is not None:
            truth, recon, sample_id = self._example
            joints = self.val_metrics.joints(torch.stack([truth, recon]).to(self.val_metrics.mean.device))
            pictures["val/reconstruction"] = save_reconstruction(
                joints[0].cpu().numpy(),
                joints[1].cpu().numpy(),
                folder / f"step-{step:08d}_reconstruction.png",
                self.skeleton,
                f"{sample_id} (MPJPE {float(values['mpjpe']):.1f} mm over the set)",
            )
        log_pictures(self.loggers, pictures, step)


def log_pictures(loggers: list[Any], pictures: dict[str, Path], step: int) -> None:
    """Send PNGs to the loggers that take images (TensorBoard, W&B); CSV keeps only the files."""
    for logger in loggers:
        if isinstance(logger, TensorBoardLogger):
            for tag, path in pictures.items():
                logger.experiment.add_image(tag, matplotlib.image.imread(str(path)), step, dataformats="HWC")
        elif isinstance(logger, WandbLogger):
            for tag, path in pictures.items():
                logger.log_image(key=tag, images=[str(path)], step=step)


def build(cfg: Any) -> tuple[VQVAETask, StageDataModule]:
    """The stage's LightningModule and DataModule; the feature size comes from the shard set."""
    shard_set = ShardSet(resolve_path(cfg.data.shards))
    datamodule = tokenizer_datamodule(cfg.data, shard_set)
    vq_values = (
        OmegaConf.to_container(cfg.model.vq, resolve=True) if OmegaConf.is_config(cfg.model.vq) else dict(cfg.model.vq)
    )
    vq_values["feature_dim"] = shard_set.feature_dim
    model = MotionVQVAE(vq_values)
    task = VQVAETask(
        model, cfg.optim, cfg.trainer.max_steps, shard_set.normalizer(), shard_set.skeleton, cfg.trainer.val_every_steps
    )
    return task, datamodule
