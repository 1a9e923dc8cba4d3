"""Text-to-motion generation throughput: the lean constrained decoder vs plain `generate()`.

Three measurements on one randomly initialised model, side by side in one run:

1. Lean vs plain, greedy with the KV cache, at each batch of `--batches`. Both produce exactly
   `--new-tokens` tokens (lean: MotionGenerator with a length request of new_tokens - 3 codes,
   plus <motion_start>, <motion_end> and eos, prompts built and answers parsed; plain:
   `model.generate()` with min = max new tokens and no constraint), so ratio = plain time / lean
   time is what a user gains over calling transformers directly. The same requests through
   MotionGenerator with generate() (`decoder="generate"`, the previous path, constraint as a
   logits processor) are timed too (`gen_ratio_bN` = its time / lean time). With `--compile`
   (the default here; MotionGenerator's default is off) the lean loop with its decoder step
   compiled by torch.compile is timed in the same rotation after one untimed call that
   compiles it: `compiled_ratio_bN` = plain time / its time, `compile_s_bN` = that first call's
   time minus its steady time (what a user waits once per batch size and budget bucket). The
   compiler's on-disk cache is a new empty folder in each run, so that is a cold compile.
2. The paper's FPS definition: batch 1, one test caption at a time (the plain t2m task, sampled
   with the paper's top-k 50), generated frames (codes x 4) / wall time, load time excluded; lean,
   through generate(), and compiled lean (compile time excluded: its graph is the batch-1 one).
3. The constraint's grammar step alone.

    python benchmarks/bench_generate.py                      # t5-small preset, batches 1 and 32
    python benchmarks/bench_generate.py --preset tiny --new-tokens 12 --repeats 1 --paper-captions 4   # quick

The text side is a synthetic T5 tokenizer of `--text-vocab` pieces (Flan-T5 has 32k), so the
output layer is as wide as a real checkpoint's. Test captions come from `--dataset` (a HumanML3D
layout folder: test.txt and texts/), else from the project's shared HumanML3D sample when present,
else from a built-in list (the source is printed).

Last line: ``bench_generate: ratio_b1=X ratio_b32=Y fps_b1=.. fps_b32=.. gen_ratio_b1=..
gen_ratio_b32=.. paper_fps=.. paper_fps_generate=.. compiled_ratio_b1=.. compiled_ratio_b32=..
compile_s_b1=.. compile_s_b32=.. paper_fps_compiled=..`` (fps_bN: lean, frames per second; the
compiled fields only with --compile). ratio_bN is what MotionGenerator gives by default.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from transformers import GenerationConfig, T5Tokenizer

from mgpt.lm.config import DecodingConfig, LMConfig
from mgpt.lm.constraints import RowCounts, TaskConstraintProcessor
from mgpt.lm.generate import GenerationRequest, MotionGenerator
from mgpt.lm.lean_decode import LeanDecoder
from mgpt.lm.model import build_model
from mgpt.lm.templates import template_ids
from mgpt.lm.vocab import MotionVocab

CAPTIONS = [
    "a man walks forward and turns around",
    "a person jumps up and down twice",
    "someone waves with the right hand",
    "a figure crouches and then stands up",
]
SHARED_SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "data" / "humanml3d_mini"


def synthetic_vocab(text_vocab: int, codebook_size: int) -> MotionVocab:
    chars = "▁abcdefghijklmnopqrstuvwxyz0123456789.,:;'\"-?!"
    pieces = [("<pad>", 0.0), ("</s>", 0.0), ("<unk>", 0.0)] + [(c, -5.0) for c in chars]
    pieces += [(f"▁w{i}", -10.0) for i in range(max(0, text_vocab - len(pieces)))]
    return MotionVocab(T5Tokenizer(vocab=pieces, extra_ids=100), codebook_size)


def test_captions(dataset: str | None, limit: int) -> tuple[list[str], str]:
    """Up to `limit` test captions (first caption of each test motion) and where they came from."""
    env = os.environ.get("MGPT_SHARED_DATA")
    folder = Path(dataset) if dataset else (Path(env) / "humanml3d_mini" if env else SHARED_SAMPLE)
    split = folder / "test.txt"
    if not split.is_file():
        split = folder / "official_splits" / "test.txt"
    captions = []
    if split.is_file():
        for motion_id in split.read_text().split():
            text = folder / "texts" / f"{motion_id}.txt"
            if text.is_file():
                first = text.read_text(encoding="utf-8").splitlines()[:1]
                captions += [line.split("#")[0] for line in first if line.strip()]
    if not captions:
        return (CAPTIONS * limit)[:limit], "built-in list"
    return (captions * limit)[:limit], f"{folder} ({len(set(captions))} test captions)"


def timed(functions: list, repeats: int) -> list[float]:
    """Median wall times of the functions, run alternately so machine load drifts hit all."""
    for fn in functions:  # warm-up (allocations, first-call paths)
        fn()
    times: list[list[float]] = [[] for _ in functions]
    for _ in range(repeats):
        for fn, out in zip(functions, times):
            start = time.perf_counter()
            fn()
            out.append(time.perf_counter() - start)
    return [statistics.median(t) for t in times]


def grammar_ms_per_step(model, vocab: MotionVocab, batch: int, device: str) -> float:
    """The lean decoder's constraint work of one step of a motion batch: state, mask of the
    logits it computes (the motion answer's rows), counts update."""
    codes = torch.full((batch,), 40, dtype=torch.long)
    motion = torch.ones(batch, dtype=torch.bool)
    proc = TaskConstraintProcessor(vocab, model.config.vocab_size, motion, codes // 2, codes)
    proc.move_to(torch.device(device))
    _, table = LeanDecoder(model)._output_rows(proc, proc.is_motion)
    counts = RowCounts.empty(batch, device)
    scores = torch.randn(batch, table.shape[1], device=device)
    tokens = torch.full((batch,), vocab.motion_offset, device=device)
    calls = 50
    start = time.perf_counter()
    for _ in range(calls):
        state = proc.state_of(counts, proc.is_motion, proc.min_codes, proc.max_codes, 5)
        scores.masked_fill(~table[state], float("-inf"))
        counts = proc.counts_after(counts, tokens)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return 1000 * (time.perf_counter() - start) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="t5-small")
    parser.add_argument("--new-tokens", type=int, default=50)
    parser.add_argument("--batches", default="1,32")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--paper-captions", type=int, default=20, help="test captions for the paper FPS")
    parser.add_argument("--dataset", default=None, help="HumanML3D-layout folder with test.txt and texts/")
    parser.add_argument("--text-vocab", type=int, default=32000)
    parser.add_argument("--codebook", type=int, default=512)
    # One thread by default: on the shared 2-core development machine two threads per process
    # thrash (every op waits for the other thread) and the timings mean nothing.
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    parser.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time the lean loop with its decoder step compiled (torch.compile)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.compile:
        # A warm inductor cache (from an earlier run) turns the compile into loading its graphs,
        # and compile_s would then not be what a first use pays.
        compiler_cache = tempfile.TemporaryDirectory(prefix="bench_generate_inductor_")
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = compiler_cache.name

    vocab = synthetic_vocab(args.text_vocab, args.codebook)
    dtype = getattr(torch, args.dtype)
    model = build_model(LMConfig(preset=args.preset, dropout_rate=0.0), vocab).to(args.device, dtype).eval()
    lean = MotionGenerator(model, vocab)
    through_generate = MotionGenerator(model, vocab, decoder="generate")
    compiled = MotionGenerator(model, vocab, compile_decoder=True) if args.compile else None
    codes = args.new_tokens - 3
    decoding = DecodingConfig(mode="greedy")
    plain_config = GenerationConfig(
        do_sample=False,
        num_beams=1,
        max_new_tokens=args.new_tokens,
        min_new_tokens=args.new_tokens,
        pad_token_id=vocab.pad_id,
        eos_token_id=vocab.eos_id,
        decoder_start_token_id=0,
        use_cache=True,
    )
    n_params = sum(p.numel() for p in model.parameters())
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"preset={args.preset} params={n_params / 1e6:.1f}M vocab={len(vocab)} device={args.device} "
        f"dtype={args.dtype} threads={args.threads} new_tokens={args.new_tokens} load_average={load:.2f}"
    )
    exact = template_ids("t2m_frames", "exact")
    summary, compiled_summary = {}, {}
    for batch in (int(b) for b in args.batches.split(",")):
        requests = [
            GenerationRequest(
                "t2m_frames",
                caption=CAPTIONS[i % len(CAPTIONS)],
                num_frames=4 * codes,
                template_id=exact[i % len(exact)],
            )
            for i in range(batch)
        ]
        enc = vocab.tokenizer([lean.prompt_for(r) for r in requests], padding=True, return_tensors="pt")
        enc = enc.to(args.device)

        def ours(generator=lean, requests=requests, batch=batch):
            results = generator.generate(requests, decoding, batch_size=batch)
            assert all(len(r.codes) == codes and not r.issues for r in results)

        def plain(enc=enc):
            with torch.no_grad():
                out = model.generate(**enc, generation_config=plain_config)
            assert out.shape[1] == args.new_tokens + 1

        functions = [ours, plain, lambda: ours(through_generate)]
        if compiled is not None:
            start = time.perf_counter()
            ours(compiled)  # compiles the step for this batch size
            first_call = time.perf_counter() - start
            functions.append(lambda: ours(compiled))
        t_lean, t_plain, t_gen, *t_compiled = timed(functions, args.repeats)
        tokens, frames = batch * args.new_tokens, batch * codes * 4
        print(
            f"batch {batch:3d}: lean {t_lean:.3f}s {tokens / t_lean:8.1f} tok/s {frames / t_lean:8.1f} FPS | "
            f"plain generate() {t_plain:.3f}s {frames / t_plain:8.1f} FPS | MotionGenerator on generate() "
            f"{t_gen:.3f}s | ratio {t_plain / t_lean:.3f} (vs generate() path {t_gen / t_lean:.3f}) | "
            f"lean {1000 * t_lean / args.new_tokens:.2f} ms per step"
        )
        summary[batch] = (t_plain / t_lean, frames / t_lean, t_gen / t_lean)
        if t_compiled:
            compiled_summary[batch] = (t_plain / t_compiled[0], first_call - t_compiled[0])
            print(
                f"batch {batch:3d}: compiled lean {t_compiled[0]:.3f}s {frames / t_compiled[0]:8.1f} FPS | "
                f"ratio {t_plain / t_compiled[0]:.3f} | first call {first_call:.1f}s (compile "
                f"{first_call - t_compiled[0]:.1f}s) | {1000 * t_compiled[0] / args.new_tokens:.2f} ms per step"
            )

    captions, source = test_captions(args.dataset, args.paper_captions)
    paper = DecodingConfig(seed=0)  # each task's own decoding: t2m sampled with top-k 50
    paper_fps = {}
    generators = [("lean", lean), ("generate", through_generate)] + ([("compiled", compiled)] if compiled else [])
    for name, generator in generators:
        generator.generate([GenerationRequest("t2m", caption=captions[0])], paper)  # warm-up
        frames, start = 0, time.perf_counter()
        for caption in captions:
            result = generator.generate([GenerationRequest("t2m", caption=caption)], paper)[0]
            frames += 4 * len(result.codes)
        paper_fps[name] = frames / (time.perf_counter() - start)
    print(
        f"paper FPS (batch 1, {len(captions)} captions from {source}, t2m sampled top-k 50): "
        f"lean {paper_fps['lean']:.1f}, MotionGenerator on generate() {paper_fps['generate']:.1f}"
        + (f", compiled lean {paper_fps['compiled']:.1f}" if compiled else "")
    )
    for batch in summary:
        ms = grammar_ms_per_step(model, vocab, batch, args.device)
        print(f"constraint (state, mask, counts) alone: {ms:.3f} ms per step at batch {batch}")
    parts = [f"ratio_b{b}={r:.3f}" for b, (r, _, _) in summary.items()]
    parts += [f"fps_b{b}={f:.1f}" for b, (_, f, _) in summary.items()]
    parts += [f"gen_ratio_b{b}={g:.3f}" for b, (_, _, g) in summary.items()]
    parts += [f"paper_fps={paper_fps['lean']:.1f}", f"paper_fps_generate={paper_fps['generate']:.1f}"]
    parts += [f"compiled_ratio_b{b}={r:.3f}" for b, (r, _) in compiled_summary.items()]
    parts += [f"compile_s_b{b}={c:.1f}" for b, (_, c) in compiled_summary.items()]
    if compiled:
        parts += [f"paper_fps_compiled={paper_fps['compiled']:.1f}"]
    print("bench_generate: " + " ".join(parts))


if __name__ == "__main__":
    main()
