"""Training rates for the GPU check: tokenizer windows/s and LM pre-training samples/s in bf16.

    .venv/bin/python benchmarks/gpu_train_rates.py --device cuda               # base sizes
    .venv/bin/python benchmarks/gpu_train_rates.py --device cpu --smoke        # tiny sizes

Tokenizer: forward + backward + AdamW of the VQ-VAE (preset base; --smoke: tiny) on batches of
64-frame windows under bf16 autocast (bench_tokenizer.py's loop). LM: forward + backward + AdamW
of the T5 (preset flan-t5-base, random weights; --smoke: flan-t5-tiny) on batches of the paper's
per-GPU size (16) of source/target token sequences of pre-training length (256 / 128 tokens),
under bf16 autocast; peak memory is the CUDA allocator's maximum over the LM steps. The first
--warmup steps are not timed.

Last line: ``gpu_train_rates: vq_windows_per_s=X lm_samples_per_s=Y lm_peak_mem_gib=Z``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_generate import synthetic_vocab
from bench_tokenizer import train_throughput

from mgpt.lm.config import LMConfig
from mgpt.lm.model import build_model
from mgpt.vq import MotionVQVAE, vq_config_from_preset


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def lm_rate(
    preset: str, batch: int, source: int, target: int, steps: int, warmup: int, device: torch.device, bf16: bool
) -> tuple[float, float]:
    """(samples/s, peak GiB; 0 on CPU) of pre-training steps under bf16 autocast."""
    vocab = synthetic_vocab(32000, 512)
    torch.manual_seed(0)
    model = build_model(LMConfig(preset=preset, dropout_rate=0.1, pretrained="none"), vocab).to(device).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-4)
    gen = torch.Generator().manual_seed(0)
    ids = torch.randint(3, len(vocab), (batch, source), generator=gen).to(device)
    labels = torch.randint(3, len(vocab), (batch, target), generator=gen).to(device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    for i in range(warmup + steps):
        if i == warmup:
            _sync(device)
            started = time.perf_counter()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            loss = model(input_ids=ids, labels=labels).loss
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    _sync(device)
    rate = batch * steps / (time.perf_counter() - started)
    peak = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else 0.0
    return rate, peak


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--smoke", action="store_true", help="tiny presets in fp32, two steps each")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--vq-batch", type=int, default=256, help="the paper's tokenizer batch")
    p.add_argument("--lm-batch", type=int, default=16, help="the paper's per-GPU batch of the base model")
    args = p.parse_args(argv)
    device = torch.device(args.device)
    vq_preset, lm_preset, source, target = "base", "flan-t5-base", 256, 128
    if args.smoke:
        vq_preset, lm_preset, source, target = "tiny", "flan-t5-tiny", 32, 16
        args.steps, args.warmup, args.vq_batch, args.lm_batch = 2, 1, 4, 4
    torch.manual_seed(0)
    vq = MotionVQVAE(vq_config_from_preset(vq_preset)).to(device)
    bf16 = not args.smoke  # bf16 autocast is slow on CPUs without bf16 units; smoke runs in fp32
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
        vq_rate = train_throughput(vq, args.vq_batch, 64, args.steps, args.warmup, device)
    print(
        f"tokenizer {vq_preset}: {vq_rate:.1f} windows/s (batch {args.vq_batch}, {'bf16 autocast' if bf16 else 'fp32'})"
    )
    rate, peak = lm_rate(lm_preset, args.lm_batch, source, target, args.steps, args.warmup, device, bf16)
    print(
        f"LM {lm_preset}: {rate:.2f} samples/s (batch {args.lm_batch}, {source}/{target} tokens), peak {peak:.2f} GiB"
    )
    print(f"gpu_train_rates: vq_windows_per_s={vq_rate:.1f} lm_samples_per_s={rate:.2f} lm_peak_mem_gib={peak:.2f}")


if __name__ == "__main__":
    main()
