"""The named evaluation protocols (`mgpt-eval --protocol`, `ProtocolConfig.protocol`).

- `paper`: the protocol behind MotionGPT's tables, as its official evaluation code runs it.
  Text-to-motion is prompted with the caption alone (the plain t2m task), the answer is sampled,
  and the evaluator gets the generated motion cut to the ground-truth length (its own length
  when shorter). Motion-to-text decodes greedily with a short answer budget; prediction and
  in-between sample, prediction without being told the length.
- `length`: the true length stated in the text-to-motion prompt and enforced on the answer
  (`--length gt`), or the model's own length (`--length predicted`), every answer decoded
  greedily (the behaviour before named protocols, so earlier numbers reproduce). An easier task:
  its numbers are not comparable with the paper.

`PAPER_DECODING` holds the paper's decoding per task, as the official code calls transformers'
`generate`: `do_sample=True` with nothing else set means transformers' defaults, top-k 50,
temperature 1, top-p 1, for text-to-motion, prediction and in-between (`max_length=128`
tokens); captions `do_sample=False` with `max_length=40`, which counts the decoder start token,
so 39 new tokens.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mgpt.eval.errors import ProtocolInputError
from mgpt.lm.config import paper_decoding

PAPER, LENGTH = "paper", "length"
PROTOCOLS = (PAPER, LENGTH)

PAPER_SAMPLING: dict[str, Any] = {
    name: getattr(paper_decoding("motion"), name) for name in ("mode", "temperature", "top_k", "top_p")
}
PAPER_DECODING: dict[str, dict[str, Any]] = {
    "t2m": dict(PAPER_SAMPLING),
    "prediction": dict(PAPER_SAMPLING),
    "inbetween": dict(PAPER_SAMPLING),
    "m2t": {"mode": "greedy", "max_new_tokens": 39},
}
LENGTH_DECODING: dict[str, dict[str, Any]] = {task: {"mode": "greedy"} for task in PAPER_DECODING}
# MultiModality needs different answers to one caption: a generator that answers text-to-motion
# deterministically samples its repeated answers with these settings instead.
MULTIMODALITY_SAMPLING: dict[str, dict[str, Any]] = {
    PAPER: dict(PAPER_SAMPLING),
    LENGTH: {"mode": "sample", "temperature": 1.0, "top_k": 0, "top_p": 1.0},
}

TASK_NAMES = {
    "t2m": "text-to-motion",
    "m2t": "motion-to-text",
    "prediction": "prediction",
    "inbetween": "in-between",
    "multimodality": "MultiModality",
}


def check_protocol(protocol: str, length: str = "gt") -> None:
    if protocol not in PROTOCOLS:
        raise ProtocolInputError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    if protocol == PAPER and length != "gt":
        raise ProtocolInputError(
            f"text-to-motion length {length!r} belongs to the length protocol; the paper "
            "protocol lets the model choose and cuts to the ground-truth length"
        )


def describe_protocol(protocol: str, length: str = "gt") -> str:
    """One sentence for table captions."""
    if protocol == PAPER:
        return (
            "Protocol: paper (text-to-motion prompted with the caption only, answers sampled, generated motions "
            "cut to the ground-truth length)"
        )
    stated = "the true length stated in the prompt and enforced" if length == "gt" else "the model's own length"
    return f"Protocol: length (text-to-motion with {stated}; not comparable with the paper)"


def describe_decoding(decoding: Mapping[str, Any]) -> str:
    """'greedy', 'sampling (temperature 1, top-k 50, top-p 1)', 'beam search (4 beams)'; '+ at most N new
    tokens' where a text budget is set."""
    mode = decoding.get("mode")
    if mode == "sample":
        top_k = decoding.get("top_k", 0)
        text = (
            f"sampling (temperature {decoding.get('temperature', 1.0):g}, "
            f"top-k {top_k if top_k else 'off'}, top-p {decoding.get('top_p', 1.0):g})"
        )
    elif mode == "beam":
        text = f"beam search ({decoding.get('num_beams')} beams)"
    else:
        text = str(mode)
    if decoding.get("max_new_tokens") is not None:
        text += f", at most {decoding['max_new_tokens']} new tokens"
    return text
