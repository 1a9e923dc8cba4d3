"""Task constraints on decoding: a table of allowed tokens per grammar state, applied by one
vectorised transformers LogitsProcessor (beam search under generate()) or by the lean decoder
from running counts (`RowCounts`, `state_of`, `counts_after`).

A motion answer is <motion_start>, then motion codes only, then <motion_end>, then eos; its number
of codes lies in [min_codes, max_codes] per row (from a requested duration: frames / 4). A text
answer holds no motion codes, boundary, mask, sentinel or pad tokens and at least one token before
eos. The state of every row is recomputed from the ids generated so far with tensor operations
(no Python loop over rows or vocabulary), so the processor stays correct when beam search
reorders rows and adds little to a decoding step.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from transformers import LogitsProcessor

from mgpt.lm.vocab import MotionVocab


@dataclass
class RowCounts:
    """What each decoding row has generated so far, all (N,): codes, and whether it has taken
    <motion_start>, <motion_end>, eos. The grammar state is a function of these."""

    n_codes: torch.Tensor
    started: torch.Tensor
    ended: torch.Tensor
    finished: torch.Tensor

    @classmethod
    def empty(cls, rows: int, device: torch.device | str) -> RowCounts:
        no = torch.zeros(rows, dtype=torch.bool, device=device)
        return cls(torch.zeros(rows, dtype=torch.long, device=device), no, no.clone(), no.clone())


class ConstraintError(ValueError):
    """Inconsistent per-row constraints (unknown answer kind, min_codes > max_codes, ...)."""


class TaskConstraintProcessor(LogitsProcessor):
    """Masks every token the task's answer grammar forbids at the current step.

    is_motion: (B,) bool, True for rows whose answer is a motion; min_codes / max_codes: (B,)
    long bounds for those rows (ignored for text rows). `logits_size` is the width of the model's
    logits, which may exceed the vocabulary (padded embeddings): the extra ids are always masked.
    Rows of beam search / multiple return sequences are mapped back to requests by
    `row // (N / B)`, transformers' layout (each request's copies are contiguous).
    """

    def __init__(
        self,
        vocab: MotionVocab,
        logits_size: int,
        is_motion: torch.Tensor,
        min_codes: torch.Tensor,
        max_codes: torch.Tensor,
    ):
        if logits_size < len(vocab):
            raise ConstraintError(f"logits of size {logits_size} cannot cover a vocabulary of {len(vocab)} ids")
        is_motion = torch.as_tensor(is_motion, dtype=torch.bool)
        min_codes = torch.as_tensor(min_codes, dtype=torch.long)
        max_codes = torch.as_tensor(max_codes, dtype=torch.long)
        if not (is_motion.shape == min_codes.shape == max_codes.shape) or is_motion.dim() != 1:
            raise ConstraintError("is_motion, min_codes and max_codes must be 1-D tensors of one length")
        if bool(((min_codes < 0) | (max_codes < 1) | (min_codes > max_codes))[is_motion].any()):
            raise ConstraintError(
                f"motion rows need 0 <= min_codes <= max_codes and max_codes >= 1, got {min_codes} {max_codes}"
            )
        self.is_motion, self.min_codes, self.max_codes = is_motion, min_codes, max_codes
        self.som, self.eom, self.eos, self.pad = vocab.motion_start_id, vocab.motion_end_id, vocab.eos_id, vocab.pad_id
        code = torch.zeros(logits_size, dtype=torch.bool)
        code[vocab.motion_offset : vocab.motion_ids_end] = True
        text = torch.zeros(logits_size, dtype=torch.bool)
        text[: len(vocab)] = True
        text[code] = False
        banned = [*vocab.motion_special_ids, *vocab.sentinel_ids, vocab.pad_id, vocab.eos_id]
        text[banned] = False
        self.code_mask = code
        som, eom, eos, pad = (_one_hot(i, logits_size) for i in (self.som, self.eom, self.eos, self.pad))
        # Every row is in one of a few grammar states; row r may take the tokens of
        # table[state[r]]. One gather per step replaces per-row mask arithmetic.
        self.table = torch.stack([som, code, code | eom, eom, eos, text, text | eos, pad])
        self.banned = ~self.table
        self._device: torch.device | None = None

    # Grammar states (rows of `table`).
    START, CODES, CODES_OR_END, END, EOS, TEXT_FIRST, TEXT, DONE = range(8)
    _tensors = ("is_motion", "min_codes", "max_codes", "code_mask", "table", "banned")

    def move_to(self, device: torch.device) -> None:
        if self._device != device:
            for name in self._tensors:
                setattr(self, name, getattr(self, name).to(device))
            self._device = device

    def states(self, input_ids: torch.LongTensor) -> torch.Tensor:
        """(N,) long: the grammar state of each decoding row."""
        self.move_to(input_ids.device)
        rows = input_ids.shape[0]
        copies = rows // self.is_motion.shape[0]
        if copies * self.is_motion.shape[0] != rows:
            raise ConstraintError(f"{rows} decoding rows do not divide into {self.is_motion.shape[0]} requests")
        motion = self.is_motion.repeat_interleave(copies)
        min_c = self.min_codes.repeat_interleave(copies)
        max_c = self.max_codes.repeat_interleave(copies)
        generated = input_ids[:, 1:]  # position 0 is the decoder start token
        counts = RowCounts(
            n_codes=self.code_mask[generated].sum(dim=1),
            started=(generated == self.som).any(dim=1),
            ended=(generated == self.eom).any(dim=1),
            finished=(generated == self.eos).any(dim=1),
        )
        return self.state_of(counts, motion, min_c, max_c, generated.shape[1])

    def state_of(
        self, counts: RowCounts, motion: torch.Tensor, min_c: torch.Tensor, max_c: torch.Tensor, steps: int
    ) -> torch.Tensor:
        """(N,) long grammar states from what each row has generated in `steps` tokens; the one
        definition of the grammar, shared by this processor and the lean decoder's running counts."""
        motion_state = torch.where(
            ~counts.started,
            self.START,
            torch.where(
                counts.ended,
                self.EOS,
                torch.where(
                    counts.n_codes >= max_c,
                    self.END,
                    torch.where(counts.n_codes >= min_c, self.CODES_OR_END, self.CODES),
                ),
            ),
        )
        text_state = self.TEXT if steps > 0 else self.TEXT_FIRST
        state = torch.where(motion, motion_state, text_state)
        return torch.where(counts.finished, self.DONE, state)

    def counts_after(self, counts: RowCounts, tokens: torch.Tensor) -> RowCounts:
        """The counts once each row has taken `tokens` (N,)."""
        return RowCounts(
            n_codes=counts.n_codes + self.code_mask[tokens],
            started=counts.started | (tokens == self.som),
            ended=counts.ended | (tokens == self.eom),
            finished=counts.finished | (tokens == self.eos),
        )

    def allowed(self, input_ids: torch.LongTensor) -> torch.Tensor:
        """(N, logits_size) bool: the tokens each row may take next."""
        return self.table[self.states(input_ids)]

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        return scores.masked_fill(self.banned[self.states(input_ids)], float("-inf"))


def _one_hot(index: int, size: int) -> torch.Tensor:
    out = torch.zeros(size, dtype=torch.bool)
    out[index] = True
    return out
