"""Framework overhead of a pre-training step: `mgpt-train stage=pretrain` vs a plain PyTorch loop.

Both train the same model (the small preset, random weights from one seed) on the same batches
(the stage's own data module over tiny token shards written here), with the same optimizer and
schedule (the stage's AdamW and warm-up/decay), the same gradient clipping and the same precision
(trainer=cpu: fp32). The stage path is the whole of `mgpt.train.run`: Lightning's loop, our
callbacks (data position, per-step seeding, checkpoint and preemption watch, throughput, learning
rate monitor), per-task loss logging to the CSV logger. The plain loop is the data loader, loss,
backward, clip, step, zero_grad. A step's time is the interval between the ends of two
consecutive steps, so data loading and everything between steps count; the median over the
timed steps after --warmup is kept, best of --repeats interleaved runs. Wall and CPU time of the
process are both taken; `overhead` is from CPU time (one thread, no loader workers), which other
jobs on a shared machine disturb far less than wall time (`wall_overhead`).

    .venv/bin/python benchmarks/bench_train_step.py                       # t5-small, batch 8
    .venv/bin/python benchmarks/bench_train_step.py --preset tiny --steps 4 --repeats 1   # quick

Last line: ``bench_train_step: overhead=X wall_overhead=.. stage_step_s=.. plain_step_s=..
stage_cpu_s=.. plain_cpu_s=..`` (overhead = stage CPU time per step / plain CPU time per step - 1).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import lightning as L
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the tests' token-shard writer: random codes, real captions
from lm_stage_fakes import tiny_token_set  # noqa: E402

import mgpt.train.app  # noqa: E402, F401  (registers the structured base config)
from mgpt.lm.objective import seq2seq_loss  # noqa: E402
from mgpt.stages.optim import build_optimizer_and_schedule, decay_groups  # noqa: E402
from mgpt.train.run import fit, prepare_run  # noqa: E402


def now() -> tuple[float, float]:
    """(wall seconds, CPU seconds of this process): on a machine shared with other jobs the CPU
    time of one single-threaded process (no loader workers) is the steadier measure of its work."""
    return time.perf_counter(), time.process_time()


class StepClock(L.Callback):
    """Wall and CPU time at the end of every training step."""

    def __init__(self) -> None:
        self.ends: list[tuple[float, float]] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.ends.append(now())


def step_time(ends: list[tuple[float, float]], warmup: int) -> tuple[float, float]:
    """Median (wall, CPU) seconds between the ends of consecutive steps after `warmup`."""
    pairs = list(zip(ends[warmup:], ends[warmup + 1 :]))
    return tuple(statistics.median(b[k] - a[k] for a, b in pairs) for k in (0, 1))


def config(tokens: Path, preset: str, batch: int, steps: int):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(REPO / "mgpt" / "conf"), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=[
                "stage=pretrain",
                "trainer=cpu",
                f"model/lm={preset}",
                "model.lm.pretrained=none",
                f"data.shards={tokens}",
                f"data.batch_size={batch}",
                "data.num_workers=0",
                f"trainer.max_steps={steps}",
                f"trainer.val_every_steps={10 * steps}",
                "trainer.enable_progress_bar=false",
                f"trainer.checkpoint_every_steps={10 * steps}",
                "model.lm.text_vocab_size=2000",
            ],
        )
    GlobalHydra.instance().clear()
    return cfg


def stage_run(cfg, run_dir: Path, warmup: int) -> tuple[float, float]:
    prepared = prepare_run(cfg, run_dir)
    clock = StepClock()
    prepared.trainer.callbacks.append(clock)
    fit(prepared)
    return step_time(clock.ends, warmup)


def plain_run(cfg, run_dir: Path, warmup: int) -> tuple[float, float]:
    """The same model, data, optimizer and clipping, without Lightning and our callbacks."""
    prepared = prepare_run(cfg, run_dir)  # seeds and builds exactly what the stage trains
    model = prepared.module.model.train()
    datamodule = prepared.datamodule
    datamodule.setup("fit")
    optim = build_optimizer_and_schedule(
        decay_groups(model, float(cfg.optim.weight_decay)), cfg.optim, int(cfg.trainer.max_steps)
    )
    optimizer, scheduler = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    clip = cfg.trainer.gradient_clip_val
    ends: list[tuple[float, float]] = []
    steps = int(cfg.trainer.max_steps)
    while len(ends) < steps:
        for batch in datamodule.train_dataloader():
            loss = seq2seq_loss(model, batch).loss
            loss.backward()
            if clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), float(clip))
            optimizer.step()
            scheduler.step()
            optimizer.zero_grad(set_to_none=True)
            ends.append(now())
            if len(ends) >= steps:
                break
    return step_time(ends, warmup)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="t5-small")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--steps", type=int, default=6, help="timed steps per run")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_train_step_") as tmp:
        work = Path(tmp)
        tokens = tiny_token_set(work / "tokens", train=4 * args.batch, val=4)
        cfg = config(tokens, args.preset, args.batch, args.warmup + args.steps + 1)
        stage, plain = [], []
        for r in range(args.repeats):
            stage.append(stage_run(cfg, work / f"stage{r}", args.warmup))
            plain.append(plain_run(cfg, work / f"plain{r}", args.warmup))
            print(
                f"run {r}: stage {stage[-1][0]:.4f} s/step ({stage[-1][1]:.4f} CPU s), "
                f"plain {plain[-1][0]:.4f} s/step ({plain[-1][1]:.4f} CPU s)"
            )
    wall_s, wall_q = min(x[0] for x in stage), min(x[0] for x in plain)
    cpu_s, cpu_q = min(x[1] for x in stage), min(x[1] for x in plain)
    print(
        f"preset={args.preset} batch={args.batch} precision={cfg.trainer.precision} threads={args.threads} "
        f"load_average={load:.2f}->{os.getloadavg()[0]:.2f}"
    )
    print(
        f"bench_train_step: overhead={cpu_s / cpu_q - 1:.4f} wall_overhead={wall_s / wall_q - 1:.4f} "
        f"stage_step_s={wall_s:.4f} plain_step_s={wall_q:.4f} stage_cpu_s={cpu_s:.4f} plain_cpu_s={cpu_q:.4f}"
    )


if __name__ == "__main__":
    main()
