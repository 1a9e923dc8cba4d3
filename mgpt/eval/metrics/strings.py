"""Captions as tensor states: torchmetrics all-gathers tensors only, so strings travel as bytes."""

from __future__ import annotations

import json
from collections.abc import Sequence

import torch


def encode_samples(preds: Sequence[str], targets: Sequence[Sequence[str]]) -> torch.Tensor:
    """Samples as UTF-8 JSON separated by NUL bytes: strings travel through tensor all-gathers."""
    blob = b"".join(json.dumps([p, list(t)]).encode("utf-8") + b"\x00" for p, t in zip(preds, targets))
    if not blob:  # no samples: an empty state of the right dtype, so ranks still gather alike
        return torch.zeros(0, dtype=torch.uint8)
    return torch.frombuffer(bytearray(blob), dtype=torch.uint8).clone()


def decode_samples(data: torch.Tensor) -> tuple[list[str], list[list[str]]]:
    preds, targets = [], []
    for chunk in bytes(data.cpu().numpy().tobytes()).split(b"\x00")[:-1]:
        pred, refs = json.loads(chunk.decode("utf-8"))
        preds.append(pred)
        targets.append(refs)
    return preds, targets
