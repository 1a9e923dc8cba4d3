"""The most text-to-motion R-Precision a tokenizer leaves its language model: each split motion's
own reconstruction (encode -> decode) scored as the answer to its caption, beside the Real row
and, with --bundle, the bundle's generated motions, in one protocol run.

An LM can at best write the codes of the ground truth, and what the tokenizer decodes from them
is the reconstruction: its R-Precision share of the Real row is the ceiling of any LM's share
with this tokenizer (an LM trained on the encoder's codes imitates them; see ReconstructionOracle).

    python benchmarks/bench_t2m_ceiling.py --evaluator runs/real_mocap/evaluator \
        --tokenizer runs/real_mocap/vqvae --shards runs/real_mocap/shards --bundle runs/real_mocap/bundle

Last line: ``bench_t2m_ceiling: real_r3=X reconstruction_r3=Y reconstruction_share=Z
[bundle_r3=U bundle_share=V] motions=N replications=R`` (share = R@3 / Real R@3).
"""

from __future__ import annotations

import argparse

from mgpt.bundle import MotionGPT
from mgpt.data.loader import ShardSet
from mgpt.eval.generators import BundleGenerator
from mgpt.eval.protocol import REAL_ROW, run_protocol
from mgpt.eval.protocol_config import ProtocolConfig
from mgpt.eval.protocol_data import load_split
from mgpt.eval.reconstruction import ReconstructionOracle, Reconstructor
from mgpt.evaluator.checkpoint import load_evaluator
from mgpt.evaluator.embedding import Embedder
from mgpt.vq.checkpoint import load_tokenizer

RECONSTRUCTION_ROW = "Tokenizer reconstruction"
BUNDLE_ROW = "MotionGPT"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--evaluator", required=True, help="an evaluator folder or checkpoint")
    parser.add_argument("--tokenizer", required=True, help="a tokenizer run folder or checkpoint")
    parser.add_argument("--shards", required=True, help="a motion shard set")
    parser.add_argument("--bundle", help="a MotionGPT bundle, scored side by side (paper protocol)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--replications", type=int, default=3)
    parser.add_argument("--group-size", type=int, default=32)
    parser.add_argument("--diversity-pairs", type=int, default=50)
    args = parser.parse_args()

    embedder = Embedder(load_evaluator(args.evaluator))
    shard_set = ShardSet(args.shards)
    entries, _ = load_split(shard_set, args.split)
    generators = {
        RECONSTRUCTION_ROW: ReconstructionOracle(Reconstructor.from_tokenizer(load_tokenizer(args.tokenizer)))
    }
    if args.bundle:
        generators[BUNDLE_ROW] = BundleGenerator(MotionGPT.from_pretrained(args.bundle), show_progress=False)
    cfg = ProtocolConfig(
        replications=args.replications,
        tasks=["t2m"],
        group_size=args.group_size,
        diversity_pairs=args.diversity_pairs,
        mm_captions=0,
        show_progress=False,
    )
    report = run_protocol(cfg, embedder, entries, generators=generators, skeleton=shard_set.skeleton)
    rows = report["results"]["t2m"]
    r3 = {name: rows[name]["r_precision_top3"]["mean"] for name in rows}
    for name in rows:
        top = [rows[name][f"r_precision_top{k}"]["mean"] for k in (1, 2, 3)]
        fid = rows[name]["fid"]["mean"]
        print(
            f"{name}: R@1/2/3 {top[0]:.3f} / {top[1]:.3f} / {top[2]:.3f}, FID {fid:.3f}, R@3 {r3[name] / r3[REAL_ROW]:.0%} of Real"
        )
    line = (
        f"bench_t2m_ceiling: real_r3={r3[REAL_ROW]:.3f} reconstruction_r3={r3[RECONSTRUCTION_ROW]:.3f} "
        f"reconstruction_share={r3[RECONSTRUCTION_ROW] / r3[REAL_ROW]:.3f}"
    )
    if args.bundle:
        line += f" bundle_r3={r3[BUNDLE_ROW]:.3f} bundle_share={r3[BUNDLE_ROW] / r3[REAL_ROW]:.3f}"
    print(f"{line} motions={report['protocol']['num_motions']} replications={args.replications}")


if __name__ == "__main__":
    main()
