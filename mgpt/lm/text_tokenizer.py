"""The text side of the vocabulary: a pretrained T5 tokenizer, or a SentencePiece model trained here.

The SentencePiece model is trained in T5's id layout (pad 0, eos 1, unk 2, no bos) so that a model
built from a preset and one loaded from a T5 checkpoint agree on the special ids. transformers'
`T5Tokenizer(vocab_file=...)` ignores the file it is given (docs/environment-notes.md), so the trained model
is wrapped with `T5Tokenizer.from_pretrained(folder)`, which reads `spiece.model` correctly.
"""

from __future__ import annotations

import io
import tempfile
from collections.abc import Iterable
from pathlib import Path

import sentencepiece as spm
from transformers import T5Tokenizer

# Characters every trained vocabulary covers, whether or not the corpus shows them.
REQUIRED_CHARS = "0123456789.,:;!?'\"-()"


class TextTokenizerError(ValueError):
    """The text tokenizer cannot be built or loaded from what was given."""


def train_sentencepiece_tokenizer(
    texts: Iterable[str], vocab_size: int, num_sentinels: int = 100, seed_folder: str | Path | None = None
) -> T5Tokenizer:
    """Train a unigram SentencePiece model on `texts` and wrap it as a T5 tokenizer.

    `vocab_size` counts the SentencePiece pieces (sentinels come on top). On a small corpus
    SentencePiece may produce fewer pieces than asked (soft limit), never more.
    `seed_folder`: where spiece.model is written (a temporary folder when None).
    """
    sentences = [t.strip() for t in texts if t and t.strip()]
    if not sentences:
        raise TextTokenizerError("no non-empty text to train the SentencePiece model on")
    if vocab_size < 16:
        raise TextTokenizerError(f"text vocab_size must be at least 16, got {vocab_size}")
    model = io.BytesIO()
    spm.SentencePieceTrainer.train(
        sentence_iterator=iter(sentences),
        model_writer=model,
        vocab_size=vocab_size,
        model_type="unigram",
        pad_id=0,
        eos_id=1,
        unk_id=2,
        bos_id=-1,
        # Small caption corpora cannot always fill the requested size; a soft limit keeps training.
        hard_vocab_limit=False,
        # Lengths ("120 frames", "4.5 seconds") read digit by digit, so any number is expressible.
        split_digits=True,
        character_coverage=1.0,
        # Templates carry {frames}/{seconds} placeholders, not numbers: digits must exist anyway.
        required_chars=REQUIRED_CHARS,
        minloglevel=2,
    )
    if seed_folder is None:
        with tempfile.TemporaryDirectory() as folder:
            return _wrap(model.getvalue(), Path(folder), num_sentinels)
    folder = Path(seed_folder)
    folder.mkdir(parents=True, exist_ok=True)
    return _wrap(model.getvalue(), folder, num_sentinels)


def _wrap(model_bytes: bytes, folder: Path, num_sentinels: int) -> T5Tokenizer:
    (folder / "spiece.model").write_bytes(model_bytes)
    # from_pretrained reads the model; extra_ids adds the <extra_id_N> sentinels in T5's layout
    # (extra_id_0 is the highest id).
    tok = T5Tokenizer.from_pretrained(str(folder), extra_ids=num_sentinels)
    # The tokenizer must not keep a handle on the (possibly temporary) folder.
    tok.vocab_file = None
    return tok


def load_text_tokenizer(pretrained: str | Path) -> T5Tokenizer:
    """The tokenizer of a local T5 / Flan-T5 folder (or a hub name where the hub is reachable)."""
    try:
        return T5Tokenizer.from_pretrained(str(pretrained))
    except (OSError, ValueError) as err:
        raise TextTokenizerError(f"cannot load a T5 tokenizer from {pretrained!r}: {err}") from err
