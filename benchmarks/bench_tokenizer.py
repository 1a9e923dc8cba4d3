"""Motion tokenizer throughput: training (windows/s) and encoding (motions/s), paper size and tiny.

    .venv/bin/python benchmarks/bench_tokenizer.py                    # CPU: batch 64, a few steps
    .venv/bin/python benchmarks/bench_tokenizer.py --quick            # shortest run
    .venv/bin/python benchmarks/bench_tokenizer.py --device cuda --batch 256 --steps 50

Training: one optimizer step = forward + backward + AdamW step of the whole VQ-VAE (EMA codebook
update and dead-code reset included) on a batch of --window-frame windows; the first --warmup
steps (codebook seeding, allocator warm-up) are not timed. Encoding: MotionVQVAE.encode over
--motions motions of lengths drawn uniformly from 40..196 frames (the benchmark range), in batches
of --encode-batch motions of similar length, as data_pipelines/build_token_shards.py does.
Inputs are random normalised features: the cost of the convolutions does not depend on the values.

Last line: ``bench_tokenizer: train_windows_per_s=X encode_motions_per_s=Y`` for the paper-size
model (preset base: width 512, K = 512 codes of 512 dims).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from mgpt.motion.skeleton import HUMANML3D
from mgpt.vq import MotionVQVAE, vq_config_from_preset

FEATURE_DIM = HUMANML3D.feature_dim


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def train_throughput(
    model: MotionVQVAE, batch: int, window: int, steps: int, warmup: int, device: torch.device
) -> float:
    gen = torch.Generator().manual_seed(0)
    data = torch.randn(batch, window, FEATURE_DIM, generator=gen).to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()
    for i in range(warmup + steps):
        if i == warmup:
            _sync(device)
            started = time.perf_counter()
        _, out = model(data)
        optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        optimizer.step()
    _sync(device)
    return batch * steps / (time.perf_counter() - started)


@torch.no_grad()
def encode_throughput(model: MotionVQVAE, motions: int, encode_batch: int, device: torch.device) -> float:
    rng = np.random.default_rng(0)
    lengths = np.sort(rng.integers(HUMANML3D.min_frames, HUMANML3D.max_frames + 1, size=motions))
    model.eval()
    model.encode(torch.randn(1, int(lengths[0]), FEATURE_DIM, device=device))  # warm-up
    _sync(device)
    started = time.perf_counter()
    for start in range(0, motions, encode_batch):
        chunk = torch.as_tensor(lengths[start : start + encode_batch])
        feats = torch.randn(len(chunk), int(chunk.max()), FEATURE_DIM, device=device)
        model.encode(feats, chunk.to(device))
    _sync(device)
    return motions / (time.perf_counter() - started)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=64, help="training windows per step (the paper: 256)")
    p.add_argument("--window", type=int, default=64)
    p.add_argument("--steps", type=int, default=5, help="timed training steps")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--motions", type=int, default=128, help="motions to encode")
    p.add_argument("--encode-batch", type=int, default=32)
    p.add_argument("--presets", default="tiny,base", help="comma-separated VQ presets")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: leave torch's default)")
    p.add_argument("--quick", action="store_true", help="3 steps of batch 16, 32 motions")
    args = p.parse_args(argv)
    if args.quick:
        args.batch, args.steps, args.warmup, args.motions = 16, 3, 1, 32
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    print(
        f"device={device} threads={torch.get_num_threads()} batch={args.batch} window={args.window} "
        f"steps={args.steps} motions={args.motions} encode_batch={args.encode_batch}"
    )
    results: dict[str, tuple[float, float]] = {}
    for preset in args.presets.split(","):
        torch.manual_seed(0)
        model = MotionVQVAE(vq_config_from_preset(preset)).to(device)
        train = train_throughput(model, args.batch, args.window, args.steps, args.warmup, device)
        encode = encode_throughput(model, args.motions, args.encode_batch, device)
        results[preset] = (train, encode)
        print(
            f"{preset}: {model.num_parameters() / 1e6:.2f}M parameters, train {train:.1f} windows/s, "
            f"encode {encode:.1f} motions/s"
        )
    if "base" in results:
        train, encode = results["base"]
        print(f"bench_tokenizer: train_windows_per_s={train:.1f} encode_motions_per_s={encode:.1f}")


if __name__ == "__main__":
    main()
