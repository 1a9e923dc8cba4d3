"""How fast a one-row product streams a weight matrix, by layout: what the lean decoder's weight
layout (mgpt/lm/lean_decode.py, `_BlockWeights`) rests on.

A batch-1 decoding step multiplies one row by every decoder weight, so it is bound by how fast the
products read those weights. Side by side in one run, for t5-small's shapes (d_model 512, d_ff
2048, 6 blocks' worth of distinct matrices, so nothing stays in cache):

- the feed-forward input projection (2048 x 512) through nn.Linear's (out, in) layout, against the
  same weights input-major, (512, 2048) contiguous, as `x @ w`;
- the self-attention's q, k, v as three (512 x 512) products, against one input-major (512, 1536);
- the feed-forward output projection (512 x 2048), whose own layout is the fast one;
- what making the input-major copies costs (a transposed copy), against a plain copy.

    python benchmarks/bench_weight_layout.py

Last line: ``bench_weight_layout: ffn_in_linear_gbps=.. ffn_in_input_major_gbps=..
qkv_separate_gbps=.. qkv_fused_input_major_gbps=.. ffn_out_linear_gbps=.. ffn_out_input_major_gbps=..
transpose_copy_ms_per_mb=.. copy_ms_per_mb=..`` (GB/s of weights read; one thread by default).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
import torch.nn.functional as F


def rate(products, nbytes: int, repeats: int) -> float:
    """GB/s of weights read, median over `repeats` passes over all the products."""
    products()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        products()
        times.append(time.perf_counter() - start)
    return nbytes / statistics.median(times) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--d-model", type=int, default=512)
    parser.add_argument("--d-ff", type=int, default=2048)
    parser.add_argument("--matrices", type=int, default=24, help="distinct matrices per kind (4 blocks' worth)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    d, ff, n = args.d_model, args.d_ff, args.matrices
    row, wide_row = torch.randn(1, d), torch.randn(1, ff)

    ffn_in = [torch.randn(ff, d) for _ in range(n)]
    ffn_in_t = [w.t().contiguous() for w in ffn_in]
    ffn_out = [torch.randn(d, ff) for _ in range(n)]
    ffn_out_t = [w.t().contiguous() for w in ffn_out]
    qkv = [[torch.randn(d, d) for _ in range(3)] for _ in range(n)]
    qkv_t = [torch.cat(ws).t().contiguous() for ws in qkv]
    ffn_bytes, qkv_bytes = n * ff * d * 4, n * 3 * d * d * 4

    readings = {}
    # Interleaved rounds, so load that drifts during the run hits every variant alike.
    for _ in range(3):
        for name, products, nbytes in (
            ("ffn_in_linear", lambda: [F.linear(row, w) for w in ffn_in], ffn_bytes),
            ("ffn_in_input_major", lambda: [row @ w for w in ffn_in_t], ffn_bytes),
            ("qkv_separate", lambda: [[F.linear(row, w) for w in ws] for ws in qkv], qkv_bytes),
            ("qkv_fused_input_major", lambda: [row @ w for w in qkv_t], qkv_bytes),
            ("ffn_out_linear", lambda: [F.linear(wide_row, w) for w in ffn_out], ffn_bytes),
            ("ffn_out_input_major", lambda: [wide_row @ w for w in ffn_out_t], ffn_bytes),
        ):
            readings.setdefault(name, []).append(rate(products, nbytes, args.repeats))
    gbps = {name: statistics.median(r) for name, r in readings.items()}

    mb = ffn_bytes / 1e6
    start = time.perf_counter()
    for w in ffn_in:
        w.t().contiguous()
    transpose_ms = 1000 * (time.perf_counter() - start) / mb
    start = time.perf_counter()
    for w in ffn_in:
        w.clone()
    copy_ms = 1000 * (time.perf_counter() - start) / mb

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"d_model={d} d_ff={ff} matrices={n} threads={args.threads} load_average={load:.2f}")
    for name, value in gbps.items():
        print(f"{name:24s} {value:6.1f} GB/s")
    print(f"transposed copy {transpose_ms:.3f} ms/MB, plain copy {copy_ms:.3f} ms/MB")
    parts = [f"{name}_gbps={value:.1f}" for name, value in gbps.items()]
    parts += [f"transpose_copy_ms_per_mb={transpose_ms:.3f}", f"copy_ms_per_mb={copy_ms:.3f}"]
    print("bench_weight_layout: " + " ".join(parts))


if __name__ == "__main__":
    main()
