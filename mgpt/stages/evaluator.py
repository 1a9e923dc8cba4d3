"""Stage `evaluator`: train the Guo et al. text-motion evaluator contrastively on a motion shard set.

    mgpt-train stage=evaluator model/evaluator=base data.shards=data/humanml3d/shards \\
        model.evaluator.word_vectors=/path/to/glove_vocab

Training: matched (caption, whole motion) pairs, motions normalised with the shard set's
statistics (an evaluator of our own is trained and used with those, not with the official
evaluator's mean/std), the margin loss of `mgpt.evaluator.contrastive` with shifted negatives drawn
from the step-seeded torch generator. AdamW with warmup + cosine (mgpt/stages/optim.py).

Validation: R-Precision Top-1/2/3 (groups of 32, or the whole split when it is smaller) and
MM Dist on the validation split, logged as `val/r_precision_top{1,2,3}` and `val/mm_dist`.

Every checkpoint folder gets `evaluator.json` (config, words, statistics) and `tagger.json`; at the
end of training rank 0 writes the portable folder `<run>/evaluator/` (mgpt/evaluator/checkpoint.py),
which `mgpt-eval --evaluator` reads.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import lightning as L
import torch
from omegaconf import OmegaConf

from mgpt.data.datamodule import StageDataModule
from mgpt.eval.metrics import MultimodalDistance, RPrecision
from mgpt.evaluator.checkpoint import EVALUATOR_FILE, EXPORT_DIR, TAGGER_FILE, evaluator_description, save_evaluator
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.model import EvaluatorModel
from mgpt.evaluator.pos_tagger import CaptionTagger
from mgpt.evaluator.words import WordVocabulary
from mgpt.motion.normalizer import Normalizer
from mgpt.stages.evaluator_data import EvaluatorData
from mgpt.stages.optim import build_optimizer_and_schedule
from mgpt.stages.step_logging import writes_step_logs

GROUP_SIZE = 32
BATCH_KEYS = ("word_ids", "pos_onehot", "text_lengths", "motion", "motion_lengths")


class EvaluatorTask(L.LightningModule):
    def __init__(
        self,
        model: EvaluatorModel,
        vocab: WordVocabulary,
        normalizer: Normalizer,
        tagger: CaptionTagger | None,
        optim: Any,
        max_steps: int,
        val_pairs: int,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.model = model
        self.vocab, self.normalizer, self.tagger = vocab, normalizer, tagger
        self.optim_cfg, self.max_steps, self.seed = optim, int(max_steps), int(seed)
        # A validation split smaller than the protocol's group of 32 is ranked as one group.
        self.group_size = max(2, min(GROUP_SIZE, int(val_pairs)))
        self.r_precision = RPrecision(top_k=min(3, self.group_size), group_size=self.group_size, seed=seed)
        self.mm_dist = MultimodalDistance()

    def setup(self, stage: str) -> None:
        strategy = self.trainer.strategy
        extra = dict(getattr(strategy, "extra_checkpoint_files", {}) or {})
        files = {EVALUATOR_FILE: json.dumps(evaluator_description(self.model.cfg, self.vocab, self.normalizer)) + "\n"}
        if self.tagger is not None:
            files[TAGGER_FILE] = self._tagger_json()
        strategy.extra_checkpoint_files = {**extra, **files}

    def _tagger_json(self) -> str:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / TAGGER_FILE
            self.tagger.save(path)
            return path.read_text()

    def configure_optimizers(self) -> dict[str, Any]:
        # Frozen word vectors (and a frozen movement encoder) stay out of the optimiser.
        params = self.model.trainable_parameters()
        decay = float(self.optim_cfg.weight_decay)
        groups = [
            {"params": [p for p in params if p.ndim >= 2], "weight_decay": decay},
            {"params": [p for p in params if p.ndim < 2], "weight_decay": 0.0},
        ]
        return build_optimizer_and_schedule(groups, self.optim_cfg, self.max_steps)

    def _inputs(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        return {k: batch[k] for k in BATCH_KEYS}

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        # StepSeeding reseeds torch every step, so the negatives' shift is reproducible on resume.
        generator = torch.Generator().manual_seed(int(torch.randint(0, 2**31 - 1, (1,))))
        out = self.model.training_loss(self._inputs(batch), generator)
        size = int(batch["motion"].shape[0])
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=size)
        if not writes_step_logs(self.trainer):
            return out["loss"]
        self.log("train/loss_pos", out["loss_pos"], batch_size=size)
        self.log("train/loss_neg", out["loss_neg"], batch_size=size)
        return out["loss"]

    def on_validation_epoch_start(self) -> None:
        self.r_precision.reset()
        self.mm_dist.reset()

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        text, motion = self.model(self._inputs(batch))
        self.r_precision.update(text, motion, batch["index"])
        self.mm_dist.update(text, motion)

    def on_validation_epoch_end(self) -> None:
        top = self.r_precision.compute()
        for k in range(top.shape[0]):
            self.log(f"val/r_precision_top{k + 1}", top[k].to(self.device), prog_bar=k == 2, sync_dist=False)
        self.log("val/mm_dist", self.mm_dist.compute().to(self.device), sync_dist=False)
        self.r_precision.reset()
        self.mm_dist.reset()

    def on_train_end(self) -> None:
        if self.trainer.is_global_zero:
            model = self.model
            was_training = model.training
            save_evaluator(
                Path(self.trainer.default_root_dir) / EXPORT_DIR, model.eval(), self.vocab, self.normalizer, self.tagger
            )
            model.train(was_training)


def evaluator_config(values: Any, **overrides: Any) -> EvaluatorConfig:
    """An EvaluatorConfig from the run config's `model.evaluator` node (unknown keys refused)."""
    data = OmegaConf.to_container(values, resolve=True) if OmegaConf.is_config(values) else dict(values)
    known = {f.name for f in fields(EvaluatorConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"model.evaluator has unknown keys {unknown}; known: {sorted(known)}")
    return replace(EvaluatorConfig(**data), **overrides)


def build(cfg: Any) -> tuple[EvaluatorTask, StageDataModule]:
    """The stage's LightningModule and DataModule; feature size and word size follow the data."""
    evaluator_cfg = evaluator_config(cfg.model.evaluator)
    data = EvaluatorData(cfg.data, evaluator_cfg)
    vectors = data.vocab.vectors
    sizes: dict[str, Any] = {"feature_dim": data.shard_set.feature_dim}
    if vectors is not None:
        sizes["word_dim"] = int(vectors.shape[1])
    evaluator_cfg = replace(evaluator_cfg, **sizes)
    model, vocab = EvaluatorModel.from_config(evaluator_cfg, data.vocab)
    task = EvaluatorTask(
        model,
        vocab,
        data.normalizer,
        data.tagger,
        cfg.optim,
        cfg.trainer.max_steps,
        val_pairs=len(data.val_items),
        seed=int(cfg.seed),
    )
    return task, data.datamodule
