"""LM training steps with and without length pools (`data.length_pool_batches`, mgpt.data.length_pool).

    .venv/bin/python benchmarks/bench_length_pool.py                          # procedural tokens
    .venv/bin/python benchmarks/bench_length_pool.py --tokens runs/real_mocap/tokens --pool 16

For each LM stage (pre-training, instruction tuning), the stage's own train loader (the config
`mgpt-train experiment=quickstart stage=<stage>` at the quickstart's batch of 32, as
launch/tiny_stages.sh runs it, `data.length_pool_batches` 1 or --pool) feeds the stage's tiny T5
(one model, the same random weights for both settings) through a plain loop: the stage's loss,
backward, AdamW step. A step's time is the interval between the ends of two consecutive steps
(the loader's share included); the median over --steps steps after --warmup is kept, best of
--repeats interleaved runs. The fill is the share of real (not padding) positions in the batches,
source and target side.

Token shards: --tokens, or built here from procedural motion shards with the quickstart's
tokenizer at random weights (benchmarks/token_loaders.py; the lengths of the examples depend on
the motions' lengths and captions, not on which codes a trained tokenizer gives).

Last line: ``bench_length_pool: pool=P pretrain_speedup=X instruct_speedup=Y pretrain_step_ms=..
pretrain_pooled_step_ms=.. instruct_step_ms=.. instruct_pooled_step_ms=.. instruct_fill=src/tgt
instruct_pooled_fill=src/tgt ...`` (speedup = step time without pools / with).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loader import make_folder, write_evaluator_captions
from token_loaders import CONF, LM_BATCH, build_tokens

from mgpt.data.shards import ShardBuildOptions, build_motion_shards
from mgpt.data.sources import open_source
from mgpt.lm.objective import seq2seq_loss
from mgpt.stages import instruct, pretrain


def stage_parts(stage: str, tokens: Path, pool: int):
    """(LM task module, train loader) of `stage` as `mgpt-train` builds them."""
    overrides = [
        "experiment=quickstart",
        f"stage={stage}",
        f"data.shards={tokens}",
        f"data.batch_size={LM_BATCH}",
        "data.val_split=none",
        "data.num_workers=0",
        "model.lm.dropout_rate=0.0",
        f"data.length_pool_batches={pool}",
    ]
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose("config", overrides=overrides)
    torch.manual_seed(0)
    module, data = (pretrain if stage == "pretrain" else instruct).build(cfg)
    return module, data.train_dataloader()


def run(stage: str, tokens: Path, pool: int, steps: int, warmup: int) -> tuple[float, float, float]:
    """(median step seconds, source fill, target fill)."""
    module, loader = stage_parts(stage, tokens, pool)
    model = module.model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    batches = iter(loader)
    times, real, padded = [], [0, 0], [0, 0]
    last = time.perf_counter()
    for step in range(warmup + steps):
        batch = next(batches)
        seq2seq_loss(model, batch).loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        now = time.perf_counter()
        if step >= warmup:
            times.append(now - last)
            mask, labels = batch["attention_mask"], batch["labels"] != -100
            real[0], padded[0] = real[0] + int(mask.sum()), padded[0] + mask.numel()
            real[1], padded[1] = real[1] + int(labels.sum()), padded[1] + labels.numel()
        last = now
    return statistics.median(times), real[0] / padded[0], real[1] / padded[1]


def procedural_tokens(work: Path, motions: int) -> Path:
    folder, shards = work / f"procedural_{motions}", work / f"procedural_{motions}_shards"
    make_folder(folder, motions, "procedural")
    if not (shards / "manifest.json").is_file():
        build_motion_shards(
            open_source("humanml3d", path=str(folder), split="train"),
            shards,
            ShardBuildOptions(overwrite=True),
            extras=write_evaluator_captions,
        )
    return build_tokens(shards, work)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="LM steps with and without length pools")
    p.add_argument("--tokens", type=Path, default=None, help="token shards (default: procedural, built here)")
    p.add_argument("--motions", type=int, default=1000, help="procedural motions when --tokens is not given")
    p.add_argument("--work-dir", default=None, help="keep the procedural data here (reused when present)")
    p.add_argument("--pool", type=int, default=16, help="data.length_pool_batches of the pooled runs")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--stages", default="pretrain,instruct")
    args = p.parse_args(argv)
    if args.pool < 2:
        p.error("--pool must be at least 2")
    torch.set_num_threads(args.threads)
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="bench_length_pool_"))
    tokens = args.tokens or procedural_tokens(work, args.motions)
    fields = [f"pool={args.pool}", f"threads={args.threads}"]
    for stage in args.stages.split(","):
        best: dict[int, tuple[float, float, float]] = {}
        for _ in range(args.repeats):
            for pool in (1, args.pool):
                reading = run(stage, tokens, pool, args.steps, args.warmup)
                print(f"{stage} pool={pool}: step {reading[0] * 1e3:.1f} ms, fill {reading[1]:.2f} / {reading[2]:.2f}")
                if pool not in best or reading[0] < best[pool][0]:
                    best[pool] = reading
        plain, pooled = best[1], best[args.pool]
        fields += [
            f"{stage}_speedup={plain[0] / pooled[0]:.2f}",
            f"{stage}_step_ms={plain[0] * 1e3:.1f}",
            f"{stage}_pooled_step_ms={pooled[0] * 1e3:.1f}",
            f"{stage}_fill={plain[1]:.2f}/{plain[2]:.2f}",
            f"{stage}_pooled_fill={pooled[1]:.2f}/{pooled[2]:.2f}",
        ]
    print("bench_length_pool: " + " ".join(fields))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
