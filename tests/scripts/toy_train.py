"""A tiny Lightning run on the project's strategies and callbacks, for the scale-out tests.

    python toy_train.py OUT DEVICES STRATEGY [--steps N]

Checkpoints go to OUT/ckpt (resumed from the newest). Kept tiny so multi-process tests stay fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import Dataset, default_collate

from mgpt.checkpoint.folders import latest_checkpoint
from mgpt.data.config import DataConfig
from mgpt.data.datamodule import StageDataModule
from mgpt.data.sampler import split_key
from mgpt.train.callbacks import DataPosition, PeriodicCheckpoint, StepSeeding
from mgpt.train.environment import build_strategy


class Numbers(Dataset):
    def __len__(self) -> int:
        return 40

    def __getitem__(self, key):
        i, _ = split_key(key)
        return torch.randn(8, generator=torch.Generator().manual_seed(i)), torch.tensor(i / 40.0)


class Regressor(L.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.Dropout(0.3), torch.nn.Linear(16, 1))

    def training_step(self, batch, batch_idx):
        x, y = batch
        return ((self.net(x).squeeze(-1) - y) ** 2).mean()

    def configure_optimizers(self):
        opt = torch.optim.AdamW(self.parameters(), lr=1e-2)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0 / (1 + s))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("out", type=Path)
    p.add_argument("devices", type=int)
    p.add_argument("strategy")
    p.add_argument("--steps", type=int, default=24)
    args = p.parse_args()
    torch.set_num_threads(1)
    L.seed_everything(0)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=args.devices,
        strategy=build_strategy(args.strategy, "cpu", ["Linear"]),
        max_steps=args.steps,
        logger=False,
        enable_progress_bar=False,
        enable_checkpointing=False,
        use_distributed_sampler=False,
        callbacks=[DataPosition(), StepSeeding(0), PeriodicCheckpoint(args.out / "ckpt", 4, keep_last=2)],
    )
    ckpt = latest_checkpoint(args.out / "ckpt")
    data = StageDataModule(DataConfig(batch_size=3, seed=1, num_workers=0), Numbers(), None, default_collate)
    trainer.fit(Regressor(), datamodule=data, ckpt_path=str(ckpt) if ckpt else None)


if __name__ == "__main__":
    main()
