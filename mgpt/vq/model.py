"""The motion tokenizer: encoder -> quantizer (ema | fsq | rvq) -> decoder, with its losses.

Every quantizer kind gives one integer code in [0, codebook_size) per time step and maps codes
back to decoder inputs (`lookup`), so encode/decode, token shards and the LM do not depend on it.

Frames per code f = 2**down_t (4 in both presets). A clip of T frames keeps its first
(T // f) * f frames and gets T // f codes; the remainder frames (at most f - 1, i.e. under 0.2 s
at 20 fps) are cropped, never padded, so decoding gives back exactly f frames per code. Clips
shorter than f frames cannot be tokenised and raise VQInputError.

Batching is exact: padded frames are masked before every convolution, so a clip's codes do not
depend on what it is batched with (tests/test_vq_model.py checks this).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import nn

from mgpt.vq.config import VQConfig, as_vq_config
from mgpt.vq.decoder import MotionDecoder
from mgpt.vq.encoder import MotionEncoder
from mgpt.vq.errors import VQInputError, VQStateError
from mgpt.vq.fsq import FiniteScalarQuantizer
from mgpt.vq.losses import VQLoss
from mgpt.vq.quantizer import EMAVectorQuantizer
from mgpt.vq.rvq import ResidualVectorQuantizer

# Value of the padded positions of a (B, T') code tensor; never a valid code index.
PAD_CODE = -1


def pad_codes(sequences: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """List of 1-D code tensors -> (B, max_len) long tensor padded with PAD_CODE, lengths (B,)."""
    if len(sequences) == 0:
        raise VQInputError("no code sequences given")
    for i, seq in enumerate(sequences):
        if seq.dim() != 1:
            raise VQInputError(f"code sequence {i} must be 1-D, got shape {tuple(seq.shape)}")
    lengths = torch.tensor([len(s) for s in sequences], dtype=torch.long)
    codes = torch.full((len(sequences), int(lengths.max())), PAD_CODE, dtype=torch.long, device=sequences[0].device)
    for i, seq in enumerate(sequences):
        codes[i, : len(seq)] = seq.to(torch.long)
    return codes, lengths.to(codes.device)


def codes_to_list(codes: torch.Tensor, code_lengths: torch.Tensor) -> list[torch.Tensor]:
    """(B, T') padded codes + lengths -> one 1-D LongTensor per clip."""
    return [codes[i, : int(n)].clone() for i, n in enumerate(code_lengths.tolist())]


Quantizer = EMAVectorQuantizer | FiniteScalarQuantizer | ResidualVectorQuantizer
_QUANTIZERS = {"ema": EMAVectorQuantizer, "fsq": FiniteScalarQuantizer, "rvq": ResidualVectorQuantizer}


def build_quantizer(cfg: VQConfig) -> Quantizer:
    """The quantizer `cfg.quantizer` names, built from the config."""
    return _QUANTIZERS[cfg.quantizer].from_config(cfg)


class MotionVQVAE(nn.Module):
    def __init__(self, cfg: VQConfig | Mapping[str, Any]) -> None:
        super().__init__()
        self.cfg = as_vq_config(cfg)
        self.encoder = MotionEncoder(self.cfg)
        self.quantizer = build_quantizer(self.cfg)
        self.decoder = MotionDecoder(self.cfg)
        self.loss_fn = VQLoss(self.cfg)

    @property
    def frames_per_code(self) -> int:
        return self.cfg.frames_per_code

    @property
    def codebook_size(self) -> int:
        return self.cfg.codebook_size

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def codebook_metadata(self) -> dict[str, Any]:
        """What a checkpoint manifest and the LM vocabulary need to know about the codes."""
        return {
            "preset": self.cfg.preset,
            "quantizer": self.cfg.quantizer,
            "feature_dim": self.cfg.feature_dim,
            "codebook_size": self.cfg.codebook_size,
            "code_dim": self.cfg.code_dim,
            "frames_per_code": self.frames_per_code,
            "initialised": self.quantizer.is_initialised,
            "active_codes": int(self.quantizer.active_codes()),
        }

    def forward(
        self, features: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reconstruct normalised features (B, T, D); mask (B, T) bool, True on valid frames.

        The mask must be a prefix mask (valid frames first). Returns recon (B, T4, D) with
        T4 = (T // f) * f, zero past each clip's cropped length, and a dict with: loss,
        loss_features, loss_joints, loss_heading, loss_commit (scalars), indices (B, T4 // f, PAD_CODE past
        each end), code_lengths (B,), mask (B, T4) (valid frames after cropping), perplexity,
        used_codes (this rank's batch), active_codes (EMA usage >= threshold, identical on all
        ranks) and reset_codes (codes revived by this step).
        In train() mode an EMA or residual quantizer updates its codebooks (EMA and dead-code reset);
        the FSQ grid has nothing to update.
        """
        self._check_features(features)
        lengths = self._lengths_from_mask(features, mask)
        x, lengths = self._crop(features, lengths)
        code_lengths = lengths // self.frames_per_code
        latents = self.encoder(x.transpose(1, 2), lengths)
        batch, code_dim, num_codes = latents.shape
        code_mask = _prefix_mask(code_lengths, num_codes)
        quant = self.quantizer(latents.transpose(1, 2).reshape(-1, code_dim), code_mask.reshape(-1))
        quantized = quant.quantized.reshape(batch, num_codes, code_dim).transpose(1, 2)
        recon = self.decoder(quantized, code_lengths).transpose(1, 2)
        frame_valid = _prefix_mask(lengths, x.shape[1])
        out = self.loss_fn(recon, x, frame_valid, quant.commit_loss)
        out["indices"] = quant.indices.reshape(batch, num_codes).masked_fill(~code_mask, PAD_CODE)
        out["code_lengths"] = code_lengths
        out["mask"] = frame_valid
        out["perplexity"] = quant.perplexity.detach()
        out["used_codes"] = quant.used_codes
        out["active_codes"] = quant.active_codes
        out["reset_codes"] = quant.reset_codes
        return recon, out

    @torch.no_grad()
    def encode(self, features: torch.Tensor, lengths: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised features (B, T, D) + lengths (B,) -> codes (B, T // f) padded with PAD_CODE
        and code lengths (B,) = lengths // f. Never changes the codebook.
        """
        if not self.quantizer.is_initialised:
            raise VQStateError(
                "the codebook was never initialised (no training step has run and no trained "
                "state_dict was loaded): tokenising with it would give meaningless codes"
            )
        self._check_features(features)
        if lengths is None:
            lengths = torch.full((features.shape[0],), features.shape[1], device=features.device)
        lengths = self._check_lengths(features, lengths)
        x, lengths = self._crop(features, lengths)
        code_lengths = lengths // self.frames_per_code
        latents = self.encoder(x.transpose(1, 2), lengths)
        batch, code_dim, num_codes = latents.shape
        indices = self.quantizer.nearest_codes(latents.transpose(1, 2).reshape(-1, code_dim))
        code_mask = _prefix_mask(code_lengths, num_codes)
        return indices.reshape(batch, num_codes).masked_fill(~code_mask, PAD_CODE), code_lengths

    def decode(
        self,
        codes: torch.Tensor | Sequence[torch.Tensor],
        code_lengths: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Codes (B, T') (+ code_lengths (B,), default all T') or a list of 1-D code tensors
        -> normalised features (B, T' * f, D); clip b has code_lengths[b] * f frames, zero after.
        Codes outside [0, codebook_size) inside a clip raise VQInputError (never clamped).
        """
        if not isinstance(codes, torch.Tensor):
            codes, code_lengths = pad_codes(codes)
        if codes.dim() != 2 or codes.dtype not in (torch.long, torch.int32, torch.int64):
            raise VQInputError(f"codes must be a (B, T') integer tensor, got {codes.dtype} {tuple(codes.shape)}")
        codes = codes.to(device=next(self.decoder.parameters()).device, dtype=torch.long)
        if code_lengths is None:
            code_lengths = torch.full((codes.shape[0],), codes.shape[1], device=codes.device)
        code_lengths = code_lengths.to(device=codes.device, dtype=torch.long)
        if code_lengths.shape != (codes.shape[0],) or bool(
            ((code_lengths < 0) | (code_lengths > codes.shape[1])).any()
        ):
            raise VQInputError(
                f"code_lengths {code_lengths.tolist()} must be one value in [0, {codes.shape[1]}] per clip"
            )
        code_mask = _prefix_mask(code_lengths, codes.shape[1])
        bad = code_mask & ((codes < 0) | (codes >= self.codebook_size))
        if bool(bad.any()):
            clips = sorted(set(bad.nonzero()[:, 0].tolist()))
            raise VQInputError(
                f"codes outside [0, {self.codebook_size}) in clips {clips}: {codes[bad].unique().tolist()[:10]}"
            )
        quantized = self.quantizer.lookup(codes.masked_fill(~code_mask, 0))
        return self.decoder(quantized.transpose(1, 2), code_lengths).transpose(1, 2)

    def _check_features(self, features: torch.Tensor) -> None:
        if not isinstance(features, torch.Tensor) or features.dim() != 3:
            raise VQInputError(
                f"features must be a (B, T, D) tensor, got {type(features).__name__} "
                f"{tuple(getattr(features, 'shape', ()))}"
            )
        if features.shape[-1] != self.cfg.feature_dim:
            raise VQInputError(
                f"features have {features.shape[-1]} dims per frame, this tokenizer was built for "
                f"{self.cfg.feature_dim} (VQConfig.feature_dim)"
            )

    def _lengths_from_mask(self, features: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        batch, frames = features.shape[:2]
        if mask is None:
            return torch.full((batch,), frames, dtype=torch.long, device=features.device)
        if mask.shape != (batch, frames):
            raise VQInputError(f"mask must have shape {(batch, frames)}, got {tuple(mask.shape)}")
        mask = mask.to(torch.bool)
        lengths = mask.sum(1)
        if not torch.equal(mask, _prefix_mask(lengths, frames)):
            raise VQInputError("mask must mark a prefix of each clip (valid frames first)")
        return self._check_lengths(features, lengths)

    def _check_lengths(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        lengths = torch.as_tensor(lengths, device=features.device).to(torch.long)
        if lengths.shape != (features.shape[0],) or bool((lengths > features.shape[1]).any()):
            raise VQInputError(f"lengths {lengths.tolist()} must be one value <= {features.shape[1]} per clip")
        short = (lengths < self.frames_per_code).nonzero().flatten().tolist()
        if short:
            raise VQInputError(
                f"clips {short} have fewer than {self.frames_per_code} frames "
                f"(lengths {lengths[short].tolist()}): too short for a single motion code"
            )
        return lengths

    def _crop(self, features: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = self.frames_per_code
        usable = (features.shape[1] // f) * f
        if usable == 0:
            raise VQInputError(f"{features.shape[1]} frames: need at least {f} for one code")
        return features[:, :usable], (lengths // f) * f


def _prefix_mask(lengths: torch.Tensor, size: int) -> torch.Tensor:
    return torch.arange(size, device=lengths.device)[None, :] < lengths[:, None]
