"""Text-motion evaluator settings (Guo et al. architecture).

The defaults are the sizes of the official HumanML3D evaluator, so that its checkpoint loads into
a model built from `EvaluatorConfig()` with `word_dim=300`. `EvaluatorConfig.tiny()` is the CPU
test size, read from its preset file.
"""

from __future__ import annotations

from dataclasses import dataclass

from mgpt.conf import preset_values


@dataclass
class EvaluatorConfig:
    preset: str = "base"
    # Joint embedding space of text and motion.
    embed_dim: int = 512
    # Pickled word list (e.g. our_vab_words.pkl, read with a restricted unpickler) and the .npy
    # of its vectors, one row per word in that order (frozen). word_vectors None: learn
    # embeddings of `word_dim` over the word list. The evaluator stage also takes a folder as
    # word_vectors (glove_vocab/: the word list + one .npy; word_dim then follows the vectors)
    # and, with neither set, learns vectors over the lemmas of the training captions.
    word_list: str | None = None
    word_vectors: str | None = None
    word_dim: int = 300
    # Fitted caption tagger (CaptionTagger JSON) for captions that come without "word/POS"
    # tokens; None: the evaluator stage fits one on the training captions that have tokens.
    tagger: str | None = None
    # One-hot part-of-speech classes (`mgpt.evaluator.words.POS_CATEGORIES`).
    pos_dim: int = 15
    text_hidden: int = 512
    # Captions keep at most this many words (plus the start/end markers).
    max_words: int = 20
    # Motion side: features of `feature_dim`, of which the last `foot_contact_dims` are dropped
    # before the movement encoder (contacts are binary and dominate small conv filters).
    feature_dim: int = 263
    foot_contact_dims: int = 4
    movement_hidden: int = 512
    movement_latent: int = 512
    motion_hidden: int = 1024
    # Frames per movement step: two stride-2 convolutions downsample time by 4.
    unit_length: int = 4
    dropout: float = 0.2
    # The original recipe pretrains the movement encoder as a motion autoencoder and keeps it
    # frozen while training the matching; True detaches it (load its weights first). False
    # trains everything end to end, which needs no pretraining stage.
    freeze_movement_encoder: bool = False
    # Contrastive loss: mismatched pairs are pushed at least `margin` apart.
    margin: float = 10.0

    @classmethod
    def tiny(cls, **overrides: object) -> EvaluatorConfig:
        """A few thousand parameters: the size tests build (mgpt/conf/model/evaluator/tiny.yaml)."""
        return cls(**{**preset_values("model/evaluator", "tiny"), **overrides})  # type: ignore[arg-type]
