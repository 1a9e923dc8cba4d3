"""The vocabulary of an LM training run: built once, stored inside every checkpoint folder.

Pre-training builds it (a saved vocabulary folder, a pretrained T5's tokenizer, or SentencePiece
trained on the train captions plus the template texts); every checkpoint folder then carries its
files next to the weights, so instruction tuning, evaluation and export read it from there and
never rebuild it.
"""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Iterable
from pathlib import Path

from mgpt.checkpoint.digests import verify_checkpoint
from mgpt.checkpoint.folders import is_complete
from mgpt.lm.config import LMConfig, pretrained_folder
from mgpt.lm.templates import PLACEHOLDERS, load_templates
from mgpt.lm.vocab import VOCAB_FILE, MotionVocab, VocabError

_BLANKS = dict.fromkeys(PLACEHOLDERS, "")


def template_corpus() -> list[str]:
    """The literal words of every template (both splits, placeholders left out), so prompts —
    the held-out ones too — tokenise into known pieces."""
    texts = []
    for split in ("train", "heldout"):
        for templates in load_templates(split).values():
            for t in templates:
                texts.extend(s for s in (t.input.format(**_BLANKS), t.output.format(**_BLANKS)) if s.strip())
    return texts


def build_stage_vocab(
    lm: LMConfig, codebook_size: int, captions: Iterable[str], vocab_dir: str | None = None
) -> MotionVocab:
    """The run's vocabulary: `vocab_dir` (a saved MotionVocab) if given, else the tokenizer of
    `lm.pretrained`, else SentencePiece trained on `captions` + the template texts. A checkpoint
    folder given as `vocab_dir` is verified against its COMPLETE marker first."""
    if vocab_dir:
        if is_complete(Path(vocab_dir)):
            verify_checkpoint(Path(vocab_dir))
        vocab = MotionVocab.from_pretrained(vocab_dir)
        if vocab.codebook_size != codebook_size:
            raise VocabError(
                f"{vocab_dir}: vocabulary for {vocab.codebook_size} codes, the token shards use {codebook_size}"
            )
        return vocab
    folder = pretrained_folder(lm)
    if folder is not None:
        return MotionVocab.from_pretrained_t5(folder, codebook_size, lm.num_sentinels)
    corpus = [c for c in captions if c.strip()] + template_corpus()
    return MotionVocab.train(corpus, codebook_size, lm.text_vocab_size, lm.num_sentinels)


def vocab_files(vocab: MotionVocab) -> dict[str, str]:
    """The vocabulary's saved files as {file name: text}, for the checkpoint folder."""
    with tempfile.TemporaryDirectory() as folder:
        vocab.save_pretrained(folder)
        files = {}
        for path in sorted(Path(folder).iterdir()):
            try:
                files[path.name] = path.read_text(encoding="utf-8")
            except UnicodeDecodeError as err:
                raise VocabError(f"vocabulary file {path.name} is binary; checkpoints store text files only") from err
    return files


def vocab_fingerprint(vocab: MotionVocab) -> dict[str, object]:
    """Plain facts that identify a vocabulary (stored in the trainer state, checked on resume)."""
    digest = hashlib.sha256()
    for name, text in vocab_files(vocab).items():
        digest.update(name.encode())
        digest.update(text.encode())
    return {
        "size": len(vocab),
        "codebook_size": vocab.codebook_size,
        "motion_offset": vocab.motion_offset,
        "sha256": digest.hexdigest(),
    }


def has_vocab(folder: str | Path) -> bool:
    return (Path(folder) / VOCAB_FILE).is_file()
