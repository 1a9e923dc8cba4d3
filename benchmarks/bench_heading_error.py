"""How much of a tokenizer's MPJPE comes from the heading: the split's motions encoded and decoded,
then scored twice, side by side in one run: as reconstructed, and with the reconstruction's root
angular velocity (feature dim 0) replaced by the real one.

The heading is the running sum of that one feature, so a small error in it turns every later pose
of a clip about the root; MPJPE (root-aligned) counts that turn, the pose itself can be right. The
gap between the two figures is what a better heading alone could gain.

    python benchmarks/bench_heading_error.py --tokenizer runs/real_mocap/vqvae --shards runs/real_mocap/shards

Last line: ``bench_heading_error: mpjpe=X mpjpe_real_heading=Y heading_share=Z clips=N`` (mm; share
= (X - Y) / X).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from mgpt.eval.metrics.reconstruction import MPJPE, joints_scale_to_mm
from mgpt.eval.protocol_data import EvalSample, load_split
from mgpt.eval.reconstruction import Reconstructor
from mgpt.motion import features_to_joints
from mgpt.vq.checkpoint import load_tokenizer

HEADING_DIM = 0  # the root's angular velocity in the HumanML3D-style feature layout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tokenizer", required=True, help="a tokenizer run folder or checkpoint")
    parser.add_argument("--shards", required=True, help="a motion shard set")
    parser.add_argument("--split", default="test")
    args = parser.parse_args()

    loaded = load_tokenizer(args.tokenizer)
    reconstruct = Reconstructor.from_tokenizer(loaded)
    entries, _ = load_split(args.shards, args.split)
    samples = [EvalSample(e.id, e.features, "", []) for e in entries]
    scale = joints_scale_to_mm(loaded.skeleton)
    as_is, real_heading = MPJPE(scale=scale), MPJPE(scale=scale)

    def joints(features: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(features_to_joints(features, skeleton=loaded.skeleton)))[None]

    for sample, (recon, _) in zip(samples, reconstruct(samples)):
        target = sample.features[: recon.shape[0]]
        fixed = recon.copy()
        fixed[:, HEADING_DIM] = target[:, HEADING_DIM]
        as_is.update(joints(recon), joints(target))
        real_heading.update(joints(fixed), joints(target))
    error, without = float(as_is.compute()), float(real_heading.compute())
    print(f"{args.split}: {len(samples)} clips, MPJPE {error:.1f} mm, with the real heading {without:.1f} mm")
    print(
        f"bench_heading_error: mpjpe={error:.1f} mpjpe_real_heading={without:.1f} "
        f"heading_share={(error - without) / error:.3f} clips={len(samples)}"
    )


if __name__ == "__main__":
    main()
