"""The text-motion evaluator of Guo et al. (CVPR 2022), the embedding every T2M metric is computed in.

- Text: word vectors + a linear embedding of the 15-way POS one-hot, a linear layer, a
  bidirectional GRU (learned initial state) over the caption, the two final states through
  Linear-LayerNorm-LeakyReLU-Linear to `embed_dim`.
- Motion: features without the foot contacts through two stride-2 convolutions ("movement"
  encoder, one step per `unit_length` = 4 frames), then a linear layer, a bidirectional GRU over
  the movement steps and the same head to `embed_dim`.

Motions are expected normalised with the evaluator's own mean/std. `training_loss(batch)` is the
whole training step, so a LightningModule only has to call it.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.contrastive import evaluator_contrastive_loss
from mgpt.evaluator.words import WordFileError, WordVocabulary


def _embedding_head(width: int, out: int) -> nn.Sequential:
    """Both GRU directions' final states (2*width) -> embedding (indices match the official layout)."""
    return nn.Sequential(nn.Linear(2 * width, width), nn.LayerNorm(width), nn.LeakyReLU(0.2), nn.Linear(width, out))


class _BiGRUEncoder(nn.Module):
    """Linear input projection, bidirectional GRU over valid steps, head on the final states."""

    def __init__(self, in_dim: int, width: int, out: int) -> None:
        super().__init__()
        self.input_proj = nn.Linear(in_dim, width)
        self.gru = nn.GRU(width, width, batch_first=True, bidirectional=True)
        self.head = _embedding_head(width, out)
        # Learned initial state of both directions, shared by every sequence in the batch.
        self.initial_state = nn.Parameter(torch.randn(2, 1, width))

    def encode(self, inputs: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """inputs (B, L, in_dim), lengths (B,) valid steps (>= 1) -> (B, out)."""
        if int(lengths.min()) < 1:
            raise ValueError("every sequence needs at least one step")
        packed = pack_padded_sequence(
            self.input_proj(inputs), lengths.detach().cpu(), batch_first=True, enforce_sorted=False
        )
        state = self.initial_state.expand(-1, inputs.shape[0], -1).contiguous()
        _, final = self.gru(packed, state)
        return self.head(torch.cat([final[0], final[1]], dim=-1))


class TextEncoder(_BiGRUEncoder):
    def __init__(self, word_dim: int, pos_dim: int, width: int, out: int) -> None:
        super().__init__(word_dim, width, out)
        # POS one-hots are embedded into word space and added to the word vector.
        self.pos_proj = nn.Linear(pos_dim, word_dim)

    def forward(self, word_vectors: torch.Tensor, pos_onehot: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        return self.encode(word_vectors + self.pos_proj(pos_onehot), lengths)


class MovementEncoder(nn.Module):
    """(B, T, D) features -> (B, T / 4, latent): two Conv1d(kernel 4, stride 2, padding 1)."""

    def __init__(self, in_dim: int, hidden: int, latent: int, dropout: float) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(in_dim, hidden, 4, 2, 1)
        self.conv2 = nn.Conv1d(hidden, latent, 4, 2, 1)
        self.dropout = nn.Dropout(dropout)
        self.act = nn.LeakyReLU(0.2)
        self.proj = nn.Linear(latent, latent)

    def forward(self, features: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        """lengths (B,) valid frames: what lies beyond is zeroed before each convolution, so a
        motion's movements equal those of the motion alone, whatever padding its batch has (the
        reference code lets the last valid steps see padded frames)."""
        x = features.transpose(1, 2)
        x = self.act(self.dropout(self.conv1(self._mask(x, lengths))))
        x = self.act(self.dropout(self.conv2(self._mask(x, None if lengths is None else lengths // 2))))
        return self.proj(x.transpose(1, 2))

    @staticmethod
    def _mask(x: torch.Tensor, lengths: torch.Tensor | None) -> torch.Tensor:
        if lengths is None:
            return x
        keep = torch.arange(x.shape[-1], device=x.device) < lengths.to(x.device).unsqueeze(1)
        return x * keep.unsqueeze(1).to(x.dtype)


class MotionEncoder(_BiGRUEncoder):
    def forward(self, movements: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        return self.encode(movements, lengths)


class EvaluatorModel(nn.Module):
    """Text and motion encoders into one embedding space.

    word_vectors: (V, word_dim) frozen vectors (GloVe) or None with `vocab_size` to learn them.
    Batches address words by id (`mgpt.evaluator.words.encode_captions`); `encode_text` also takes
    ready word vectors.
    """

    def __init__(
        self, cfg: EvaluatorConfig, word_vectors: torch.Tensor | None = None, vocab_size: int | None = None
    ) -> None:
        super().__init__()
        self.cfg = cfg
        if word_vectors is not None:
            if word_vectors.shape[1] != cfg.word_dim:
                raise ValueError(
                    f"word vectors are {word_vectors.shape[1]}-d but the config says word_dim={cfg.word_dim}"
                )
            self.word_embedding = nn.Embedding.from_pretrained(word_vectors.float(), freeze=True)
        elif vocab_size is not None:
            self.word_embedding = nn.Embedding(vocab_size, cfg.word_dim)
        else:
            raise ValueError("give word_vectors (frozen) or vocab_size (learned word embeddings)")
        self.text_encoder = TextEncoder(cfg.word_dim, cfg.pos_dim, cfg.text_hidden, cfg.embed_dim)
        self.movement_encoder = MovementEncoder(
            cfg.feature_dim - cfg.foot_contact_dims, cfg.movement_hidden, cfg.movement_latent, cfg.dropout
        )
        self.motion_encoder = MotionEncoder(cfg.movement_latent, cfg.motion_hidden, cfg.embed_dim)

    @classmethod
    def from_config(
        cls, cfg: EvaluatorConfig, vocab: WordVocabulary | None = None
    ) -> tuple[EvaluatorModel, WordVocabulary]:
        """Model and vocabulary from `cfg.word_list` / `cfg.word_vectors` (or a given vocabulary)."""
        if vocab is None:
            if cfg.word_list is None:
                raise WordFileError(
                    "EvaluatorConfig.word_list is not set: name the pickled word list (our_vab_words.pkl)"
                )
            vocab = WordVocabulary.from_files(cfg.word_list, cfg.word_vectors)
        if vocab.vectors is not None:
            return cls(cfg, word_vectors=torch.from_numpy(vocab.vectors)), vocab
        return cls(cfg, vocab_size=len(vocab)), vocab

    def encode_text(
        self,
        pos_onehot: torch.Tensor,
        lengths: torch.Tensor,
        word_ids: torch.Tensor | None = None,
        word_vectors: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(B, L) word ids or (B, L, word_dim) vectors, (B, L, 15) one-hots, (B,) lengths -> (B, E)."""
        if word_vectors is None:
            if word_ids is None:
                raise ValueError("encode_text needs word_ids or word_vectors")
            word_vectors = self.word_embedding(word_ids)
        return self.text_encoder(word_vectors, pos_onehot, lengths)

    def encode_motion(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """(B, T, feature_dim) normalised features, (B,) frame counts -> (B, E).

        Only whole units of `unit_length` frames count; a motion needs at least one unit.
        """
        if features.shape[-1] != self.cfg.feature_dim:
            raise ValueError(
                f"motion features are {features.shape[-1]}-d, the evaluator expects {self.cfg.feature_dim}"
            )
        unit = self.cfg.unit_length
        steps = torch.div(lengths, unit, rounding_mode="floor")
        if int(steps.min()) < 1:
            raise ValueError(f"motions need at least {unit} frames, got {int(lengths.min())}")
        usable = features.shape[1] - features.shape[1] % unit
        steps = steps.clamp(max=usable // unit)
        contact_free = features[:, :usable, : features.shape[-1] - self.cfg.foot_contact_dims]
        movements = self.movement_encoder(contact_free, steps * unit)
        if self.cfg.freeze_movement_encoder:
            movements = movements.detach()
        return self.motion_encoder(movements, steps)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """What an optimiser should update (frozen word vectors / movement encoder excluded)."""
        return [
            p
            for name, p in self.named_parameters()
            if p.requires_grad and not (self.cfg.freeze_movement_encoder and name.startswith("movement_encoder."))
        ]

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(text embeddings, motion embeddings) of a batch; see `training_loss` for the keys."""
        text = self.encode_text(
            batch["pos_onehot"],
            batch["text_lengths"],
            word_ids=batch.get("word_ids"),
            word_vectors=batch.get("word_vectors"),
        )
        motion = self.encode_motion(batch["motion"], batch["motion_lengths"])
        return text, motion

    def training_loss(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Contrastive loss of matched pairs.

        batch: "word_ids" (B, L) long (or "word_vectors" (B, L, word_dim)), "pos_onehot"
        (B, L, 15), "text_lengths" (B,), "motion" (B, T, feature_dim) normalised, "motion_lengths"
        (B,). Returns {"loss", "loss_pos", "loss_neg"}; "loss" is what to minimise.
        """
        text, motion = self(batch)
        return evaluator_contrastive_loss(text, motion, self.cfg.margin, generator)
