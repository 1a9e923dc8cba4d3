"""Tokenizer reconstruction (the paper's Table 8): encode -> decode every test motion, then score.

MPJPE, PA-MPJPE and ACCL in millimetres on the joints recovered from the features, FID and
Diversity of the reconstructions in the evaluator's space, codebook perplexity and used codes
over the split (FID and Diversity need an evaluator and are left empty without one).
Reconstruction is deterministic; replications differ only in the clips the
caption draw selects and in the Diversity pairs.

`ReconstructionOracle` scores the same reconstructions as text-to-motion answers: the most a
language model that writes this tokenizer's codes can reach (benchmarks/bench_t2m_ceiling.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mgpt.eval.generators import GeneratorError, GroundTruthGenerator
from mgpt.eval.metrics import MPJPE, PAMPJPE, AccelerationError, CodeUsage, joints_scale_to_mm
from mgpt.eval.protocol_data import EvalSample
from mgpt.eval.protocol_tasks import TaskContext, Values, distribution_metrics
from mgpt.motion import features_to_joints
from mgpt.motion.normalizer import Normalizer
from mgpt.vq.checkpoint import normalized_batch


@dataclass
class Reconstructor:
    """A motion tokenizer (MotionVQVAE) with the statistics it was trained with."""

    model: torch.nn.Module
    normalizer: Normalizer
    skeleton: str = "humanml3d"
    batch_size: int = 32

    @classmethod
    def from_tokenizer(cls, loaded) -> Reconstructor:
        """From `mgpt.vq.checkpoint.load_tokenizer(...)`."""
        return cls(loaded.model, loaded.normalizer, loaded.skeleton)

    @classmethod
    def from_bundle(cls, bundle) -> Reconstructor:
        """From a `MotionGPT` bundle (its tokenizer)."""
        return cls(bundle.vq, bundle.normalizer, bundle.spec.skeleton)

    @property
    def codebook_size(self) -> int:
        return int(self.model.codebook_size)

    @torch.no_grad()
    def __call__(self, samples: list[EvalSample]) -> list[tuple[np.ndarray, np.ndarray]]:
        """(reconstructed un-normalised features, codes) of each sample's motion."""
        motions = [s.features for s in samples]
        device = next(self.model.parameters()).device
        out = []
        for start in range(0, len(motions), self.batch_size):
            batch, lengths = normalized_batch(motions[start : start + self.batch_size], self.normalizer)
            codes, code_lengths = self.model.encode(batch.to(device), lengths.to(device))
            decoded = self.model.decode(codes, code_lengths).float().cpu().numpy()
            fpc = self.model.frames_per_code
            for i, n in enumerate(code_lengths.tolist()):
                recon = np.asarray(self.normalizer.denormalize(decoded[i, : n * fpc]), dtype=np.float32)
                out.append((recon, codes[i, :n].cpu().numpy()))
        return out


class ReconstructionOracle(GroundTruthGenerator):
    """Answers text-to-motion with the tokenizer's reconstruction of each observed ground truth.

    An LM can at best write the codes the encoder gives the ground truth, and the tokenizer decodes
    those to this reconstruction, so its R-Precision bounds what any LM reaches with the tokenizer
    (one that wrote better codes than the encoder's own could pass it; a trained LM imitates them).
    It answers text-to-motion only: run it under a protocol whose tasks are ["t2m"].
    """

    def __init__(self, reconstruct: Reconstructor) -> None:
        super().__init__()
        self.reconstruct = reconstruct

    def t2m(self, captions: list[str], lengths: list[int] | None) -> list[np.ndarray]:
        samples = self._samples
        super().t2m(captions, lengths)  # the request must be about the observed samples
        return [recon for recon, _ in self.reconstruct(samples)]

    def _t2m_only(self, *_: object) -> list:
        raise GeneratorError("ReconstructionOracle answers text-to-motion only (tasks=['t2m'])")

    m2t = predict = inbetween = _t2m_only


def reconstruction(ctx: TaskContext, tokenizer: Reconstructor | None, samples: list[EvalSample]) -> Values:
    """Table 8 row of `tokenizer`; None scores the real motions themselves (the Real row)."""
    emb = ctx.embedder
    real = emb.motions([s.features for s in samples]) if emb is not None else None
    if tokenizer is None:
        return {
            "mpjpe": None,
            "pa_mpjpe": None,
            "accl": None,
            **distribution_metrics(ctx, real, real),
            "perplexity": None,
            "used_codes": None,
        }
    results = tokenizer(samples)
    scale = joints_scale_to_mm(ctx.skeleton)
    mpjpe, pa, accl = MPJPE(scale=scale), PAMPJPE(scale=scale), AccelerationError(scale=scale)
    usage = CodeUsage(tokenizer.codebook_size)
    for sample, (recon, codes) in zip(samples, results):
        frames = recon.shape[0]
        pred = torch.as_tensor(np.asarray(features_to_joints(recon, skeleton=ctx.skeleton)))[None]
        target = torch.as_tensor(np.asarray(features_to_joints(sample.features[:frames], skeleton=ctx.skeleton)))[None]
        mpjpe.update(pred, target)
        pa.update(pred, target)
        if frames >= 3:
            accl.update(pred, target)
        usage.update(torch.as_tensor(codes, dtype=torch.long))
    perplexity, used = usage.compute()[:2]
    out: Values = {"mpjpe": float(mpjpe.compute()), "pa_mpjpe": float(pa.compute()), "accl": float(accl.compute())}
    if emb is not None:
        out.update(distribution_metrics(ctx, real, emb.motions([r for r, _ in results])))
    else:  # FID and Diversity live in an evaluator's embedding space
        out.update({"fid": None, "diversity": None})
    out.update({"perplexity": float(perplexity), "used_codes": float(used)})
    return out
