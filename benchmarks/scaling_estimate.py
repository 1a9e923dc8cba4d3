"""Expected per-GPU throughput and 8 -> 64 GPU scaling efficiency of each training stage.

Measured here: the FLOPs of one training step (torch's FlopCounterMode, exact for the matmuls and
convolutions that dominate) and its CPU wall time. Assumed (printed): the sustained throughput of a
V100 at the precision mgpt picks there (fp32 for T5 — V100 has no bf16 and T5 overflows in fp16 —
and fp16-mixed for the tokenizer), and the bus bandwidth of NCCL's ring all-reduce inside a node
(NVLink) and across nodes (InfiniBand). Time per step at N GPUs with the global batch fixed:

    compute(N) = flops_per_sample * global_batch / N / sustained_flops
    allreduce  = 2 (N - 1) / N * gradient_bytes / bus_bandwidth(N)
    step(N)    = compute(N) + max(0, allreduce - overlap * backward(N))     (DDP overlaps buckets)
    efficiency = (step(8) * 8) / (step(N) * N)

    python benchmarks/scaling_estimate.py [--quick]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import torch
from torch.utils.flop_counter import FlopCounterMode

V100_SUSTAINED = {"fp32": 15.7e12 * 0.45, "fp16-mixed": 125e12 * 0.25}
NVLINK_BUS_BW = 130e9  # bytes/s, NCCL all-reduce bus bandwidth inside a DGX-1 class node
IB_BUS_BW = 11e9  # bytes/s, one 100 Gb/s EDR link per node
BACKWARD_OVERLAP = 0.8  # share of the backward pass that hides the all-reduce


@dataclass
class Stage:
    name: str
    precision: str
    global_batch: int
    build: object  # () -> (model, step(batch) -> loss)
    sample_batch: int


def _vq_stage(preset: str, batch: int):
    from mgpt.vq.config import vq_config_from_preset
    from mgpt.vq.model import MotionVQVAE

    model = MotionVQVAE(vq_config_from_preset(preset))
    x = torch.randn(batch, 64, 263)

    def step():
        _, out = model(x)
        return out["loss"]

    return model, step


def _lm_stage(preset: str, batch: int, src: int = 96, tgt: int = 64, vocab: int = 32128 + 520):
    from transformers import T5ForConditionalGeneration

    from mgpt.lm.presets import preset_config

    model = T5ForConditionalGeneration(preset_config(preset, vocab))
    ids = torch.randint(2, vocab, (batch, src))
    labels = torch.randint(2, vocab, (batch, tgt))

    def step():
        return model(input_ids=ids, labels=labels).loss

    return model, step


def measure(build, batch: int, repeats: int) -> tuple[float, float, int, float]:
    """(flops per sample, backward share of flops, gradient bytes, CPU seconds per sample)."""
    model, step = build(batch)
    model.train()
    counter = FlopCounterMode(display=False)
    with counter:
        loss = step()
        forward_flops = counter.get_total_flops()
        loss.backward()
    total = counter.get_total_flops()
    grad_bytes = sum(p.numel() * 4 for p in model.parameters() if p.requires_grad)
    started = time.perf_counter()
    for _ in range(repeats):
        model.zero_grad(set_to_none=True)
        step().backward()
    cpu = (time.perf_counter() - started) / repeats / batch
    return total / batch, (total - forward_flops) / total, grad_bytes, cpu


def estimate(
    flops_per_sample: float, backward_share: float, grad_bytes: int, precision: str, global_batch: int, gpus: int
) -> tuple[float, float]:
    """(seconds per step, samples/s per GPU) at `gpus` GPUs, 8 per node."""
    compute = flops_per_sample * global_batch / gpus / V100_SUSTAINED[precision]
    bus = NVLINK_BUS_BW if gpus <= 8 else IB_BUS_BW
    allreduce = 2 * (gpus - 1) / gpus * grad_bytes / bus
    step = compute + max(0.0, allreduce - BACKWARD_OVERLAP * backward_share * compute)
    return step, global_batch / step / gpus


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small/base only, one timing repeat")
    args = p.parse_args()
    torch.manual_seed(0)
    stages = [
        ("vqvae (base, 64-frame windows)", "fp16-mixed", 256, lambda b: _vq_stage("base", b), 8),
        ("pretrain/instruct (small)", "fp32", 256, lambda b: _lm_stage("t5-small", b), 4),
        ("pretrain/instruct (base)", "fp32", 256, lambda b: _lm_stage("t5-base", b), 2),
    ]
    if not args.quick:
        stages.append(("pretrain/instruct (large)", "fp32", 256, lambda b: _lm_stage("t5-large", b), 1))
    repeats = 1 if args.quick else 2
    print(
        f"assumed V100 sustained: {', '.join(f'{k} {v / 1e12:.1f} TFLOP/s' for k, v in V100_SUSTAINED.items())}; "
        f"all-reduce bus bandwidth NVLink {NVLINK_BUS_BW / 1e9:.0f} GB/s, IB {IB_BUS_BW / 1e9:.0f} GB/s"
    )
    rows = []
    for name, precision, global_batch, build, batch in stages:
        flops, bwd_share, grad_bytes, cpu = measure(build, batch, repeats)
        base_step, _ = estimate(flops, bwd_share, grad_bytes, precision, global_batch, 8)
        line = [name, f"{flops / 1e9:.1f}", f"{grad_bytes / 2**20:.0f}", f"{1 / cpu:.2f}"]
        for gpus in (8, 16, 32, 64):
            step, per_gpu = estimate(flops, bwd_share, grad_bytes, precision, global_batch, gpus)
            line.append(f"{per_gpu:.0f} / {base_step * 8 / (step * gpus):.2f}")
        for gpus in (16, 32, 64):  # weak scaling: the per-GPU batch of 8 GPUs kept, global batch grows
            step, _ = estimate(flops, bwd_share, grad_bytes, precision, global_batch * gpus // 8, gpus)
            line.append(f"{base_step / step:.2f}")
        rows.append(line)
    header = [
        "stage",
        "GFLOP/sample",
        "grad MiB",
        "CPU samples/s",
        "8 GPUs",
        "16",
        "32",
        "64",
        "weak 16",
        "weak 32",
        "weak 64",
    ]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for line in rows:
        print("| " + " | ".join(line) + " |")
    print(
        "(8..64: estimated samples/s per GPU / efficiency vs 8 GPUs with the global batch fixed at 256;"
        " weak: efficiency when the per-GPU batch of the 8-GPU run is kept and the global batch grows)"
    )
    vq, lm = rows[0], rows[2]
    print(
        f"scaling_estimate: vq_strong64={vq[7].split(' / ')[1]} vq_weak64={vq[10]} "
        f"lm_base_strong64={lm[7].split(' / ')[1]} lm_base_weak64={lm[10]}"
    )


if __name__ == "__main__":
    main()
