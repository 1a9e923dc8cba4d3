"""The T2M evaluator: shapes, padding/contact invariance, loss, official weights, word files."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from mgpt.eval.metrics.retrieval import RPrecision
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.contrastive import margin_contrastive_loss, shifted_negatives
from mgpt.evaluator.model import EvaluatorModel
from mgpt.evaluator.official import OfficialCheckpointError, load_official_evaluator, load_official_weights
from mgpt.evaluator.words import (
    POS_INDEX,
    WordFileError,
    WordVocabulary,
    encode_captions,
    load_word_list,
)

WORDS = ["sos", "eos", "unk", "a", "man", "walk", "left", "kick", "person"]


def _vocab(dim: int = 8) -> WordVocabulary:
    return WordVocabulary(list(WORDS), np.random.default_rng(0).normal(size=(len(WORDS), dim)).astype(np.float32))


def _batch(model: EvaluatorModel, vocab: WordVocabulary, frames: int = 24) -> dict[str, torch.Tensor]:
    enc = encode_captions([["a/DET", "man/NOUN", "walk/VERB"], ["kick/VERB", "left/ADJ"]], vocab)
    return {
        "word_ids": enc.word_ids,
        "pos_onehot": enc.pos_onehot,
        "text_lengths": enc.lengths,
        "motion": torch.randn(2, frames, model.cfg.feature_dim),
        "motion_lengths": torch.tensor([frames, 12]),
    }


def test_forward_shapes_and_loss_keys() -> None:
    vocab = _vocab()
    model = EvaluatorModel(EvaluatorConfig.tiny(), word_vectors=torch.from_numpy(vocab.vectors))
    batch = _batch(model, vocab)
    text, motion = model(batch)
    assert text.shape == motion.shape == (2, 16)
    losses = model.training_loss(batch, generator=torch.Generator().manual_seed(0))
    assert set(losses) == {"loss", "loss_pos", "loss_neg"}
    assert torch.isclose(losses["loss"], losses["loss_pos"] + losses["loss_neg"])
    losses["loss"].backward()
    assert model.word_embedding.weight.grad is None  # file vectors stay frozen
    assert model.text_encoder.gru.weight_ih_l0.grad is not None
    assert model.movement_encoder.conv1.weight.grad is not None
    assert id(model.word_embedding.weight) not in {id(p) for p in model.trainable_parameters()}

    frozen = EvaluatorModel(EvaluatorConfig.tiny(freeze_movement_encoder=True), vocab_size=len(WORDS))
    frozen.training_loss(_batch(frozen, vocab))["loss"].backward()
    assert frozen.movement_encoder.conv1.weight.grad is None
    assert frozen.motion_encoder.gru.weight_ih_l0.grad is not None
    trainable = {id(p) for p in frozen.trainable_parameters()}
    assert id(frozen.movement_encoder.proj.weight) not in trainable and id(frozen.word_embedding.weight) in trainable


def test_padding_and_foot_contacts_do_not_change_embeddings() -> None:
    model = EvaluatorModel(EvaluatorConfig.tiny(), vocab_size=len(WORDS)).eval()
    motion = torch.randn(1, 16, 263)
    padded = torch.cat([motion, 100 * torch.randn(1, 8, 263)], dim=1)
    lengths = torch.tensor([16])
    ref = model.encode_motion(motion, lengths)
    assert torch.allclose(model.encode_motion(padded, lengths), ref, atol=1e-5)
    contacts_flipped = motion.clone()
    contacts_flipped[..., -4:] = 1 - contacts_flipped[..., -4:]
    assert torch.allclose(model.encode_motion(contacts_flipped, lengths), ref, atol=1e-6)
    # A frame that is used does change it.
    changed = motion.clone()
    changed[:, 3, :10] += 5
    assert not torch.allclose(model.encode_motion(changed, lengths), ref, atol=1e-4)
    with pytest.raises(ValueError, match="at least 4 frames"):
        model.encode_motion(motion, torch.tensor([3]))


def test_caption_encoding_markers_vip_unknown_and_truncation() -> None:
    vocab = _vocab()
    enc = encode_captions([["a/DET", "man/NOUN", "zebra/NOUN", "left/ADJ"], ["walk/VERB"] * 30], vocab, max_words=20)
    assert enc.word_ids.shape == (2, 22)
    assert enc.lengths.tolist() == [6, 22]
    ids, pos = enc.word_ids[0].tolist(), enc.pos_onehot[0].argmax(-1).tolist()
    assert ids[:6] == [0, 3, 4, 2, 6, 1]  # sos a man unk left eos
    assert pos[:6] == [POS_INDEX[p] for p in ("OTHER", "DET", "NOUN", "OTHER", "Loc_VIP", "OTHER")]
    assert enc.pos_onehot.sum(-1).eq(1).all()


def test_contrastive_loss_hand_values_and_shift() -> None:
    a = torch.tensor([[0.0, 0.0], [0.0, 0.0]])
    b = torch.tensor([[3.0, 4.0], [0.0, 1.0]])  # distances 5 and 1
    pos = margin_contrastive_loss(a, b, torch.tensor([False, False]), margin=10.0)
    neg = margin_contrastive_loss(a, b, torch.tensor([True, True]), margin=10.0)
    assert pos.item() == pytest.approx((25 + 1) / 2, rel=1e-4)
    assert neg.item() == pytest.approx((25 + 81) / 2, rel=1e-4)
    gen = torch.Generator().manual_seed(0)
    for _ in range(50):
        idx = shifted_negatives(4, gen)
        assert (idx != torch.arange(4)).all() and sorted(idx.tolist()) == [0, 1, 2, 3]


def _official_checkpoint(word_dim: int = 300) -> dict[str, dict[str, torch.Tensor]]:
    """Random tensors with the names and shapes of the official finest.tar (sizes 512/512/1024)."""

    def gru(width: int) -> dict[str, tuple[int, ...]]:
        shapes = {}
        for suffix in ("", "_reverse"):
            shapes.update(
                {
                    f"gru.weight_ih_l0{suffix}": (3 * width, width),
                    f"gru.weight_hh_l0{suffix}": (3 * width, width),
                    f"gru.bias_ih_l0{suffix}": (3 * width,),
                    f"gru.bias_hh_l0{suffix}": (3 * width,),
                }
            )
        return shapes

    def head(width: int) -> dict[str, tuple[int, ...]]:
        return {
            "output_net.0.weight": (width, 2 * width),
            "output_net.0.bias": (width,),
            "output_net.1.weight": (width,),
            "output_net.1.bias": (width,),
            "output_net.3.weight": (512, width),
            "output_net.3.bias": (512,),
            "hidden": (2, 1, width),
        }

    shapes = {
        "text_encoder": {
            "pos_emb.weight": (word_dim, 15),
            "pos_emb.bias": (word_dim,),
            "input_emb.weight": (512, word_dim),
            "input_emb.bias": (512,),
            **gru(512),
            **head(512),
        },
        "movement_encoder": {
            "main.0.weight": (512, 259, 4),
            "main.0.bias": (512,),
            "main.3.weight": (512, 512, 4),
            "main.3.bias": (512,),
            "out_net.weight": (512, 512),
            "out_net.bias": (512,),
        },
        "motion_encoder": {"input_emb.weight": (1024, 512), "input_emb.bias": (1024,), **gru(1024), **head(1024)},
    }
    gen = torch.Generator().manual_seed(0)
    return {net: {k: torch.randn(s, generator=gen) for k, s in params.items()} for net, params in shapes.items()}


def test_official_name_mapping_on_synthetic_checkpoint(tmp_path) -> None:
    ckpt = _official_checkpoint()
    model = EvaluatorModel(EvaluatorConfig(), vocab_size=5)
    load_official_weights(model, ckpt)
    assert torch.equal(model.text_encoder.pos_proj.weight, ckpt["text_encoder"]["pos_emb.weight"])
    assert torch.equal(model.text_encoder.initial_state, ckpt["text_encoder"]["hidden"])
    assert torch.equal(model.movement_encoder.conv2.weight, ckpt["movement_encoder"]["main.3.weight"])
    assert torch.equal(model.motion_encoder.head[3].bias, ckpt["motion_encoder"]["output_net.3.bias"])
    assert torch.equal(
        model.motion_encoder.gru.weight_hh_l0_reverse, ckpt["motion_encoder"]["gru.weight_hh_l0_reverse"]
    )

    del ckpt["movement_encoder"]["out_net.bias"]
    with pytest.raises(OfficialCheckpointError, match="movement_encoder.proj.bias"):
        load_official_weights(EvaluatorModel(EvaluatorConfig(), vocab_size=5), ckpt)


def test_load_official_evaluator_from_files(tmp_path) -> None:
    words = ["sos", "eos", "unk", "walk"]
    (tmp_path / "our_vab_words.pkl").write_bytes(pickle.dumps(words))
    np.save(tmp_path / "our_vab_data.npy", np.random.default_rng(0).normal(size=(4, 300)).astype(np.float32))
    with pytest.raises(OfficialCheckpointError, match="finest.tar"):
        load_official_evaluator(tmp_path / "finest.tar", tmp_path)
    torch.save({**_official_checkpoint(), "epoch": 3, "iter": 7}, tmp_path / "finest.tar")
    model, vocab = load_official_evaluator(tmp_path / "finest.tar", tmp_path)
    assert not model.training and vocab.words == words
    enc = encode_captions([["walk/VERB"]], vocab)
    emb = model.encode_text(enc.pos_onehot, enc.lengths, word_ids=enc.word_ids)
    assert emb.shape == (1, 512)


class _Exploit:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_restricted_unpickler_rejects_code(tmp_path) -> None:
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps(["sos", _Exploit()]))
    with pytest.raises(WordFileError, match="refusing to unpickle .*system"):
        load_word_list(evil)
    with pytest.raises(WordFileError, match="does not exist"):
        load_word_list(tmp_path / "absent.pkl")
    plain = tmp_path / "words.pkl"
    plain.write_bytes(pickle.dumps({"sos": 0, "eos": 1, "unk": 2}))
    assert load_word_list(plain) == ["sos", "eos", "unk"]


def test_real_word_files_load(shared_data) -> None:
    folder = shared_data / "glove_vocab"
    words = load_word_list(folder / "our_vab_words.pkl")
    assert len(words) == 4199 and words[:3] == ["sos", "eos", "unk"]
    assert load_word_list(folder / "our_vab_idx.pkl") == words
    vocab = WordVocabulary.from_folder(folder)
    assert vocab.vectors.shape == (4199, 50)
    cfg = EvaluatorConfig.tiny(
        word_dim=50,
        word_list=str(folder / "our_vab_words.pkl"),
        word_vectors=str(folder / "our_vab_data_glove6B_50d.npy"),
    )
    model, vocab = EvaluatorModel.from_config(cfg)
    assert torch.equal(
        model.word_embedding.weight[vocab.index["kick"]], torch.from_numpy(vocab.vectors[vocab.index["kick"]])
    )
    learned, _ = EvaluatorModel.from_config(EvaluatorConfig.tiny(word_list=cfg.word_list))
    assert learned.word_embedding.weight.shape == (4199, 8) and learned.word_embedding.weight.requires_grad


def test_tiny_evaluator_learns_separable_pairs() -> None:
    """8 caption classes <-> 8 motion classes: a few training steps lift Top-3 far above chance."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    classes, words = 8, [f"w{i}" for i in range(8)]
    vocab = WordVocabulary(["sos", "eos", "unk", *words])
    cfg = EvaluatorConfig.tiny(feature_dim=12, foot_contact_dims=4, dropout=0.0)
    model = EvaluatorModel(cfg, vocab_size=len(vocab))
    patterns = torch.randn(classes, 8, generator=gen) * 2

    def sample(n: int) -> dict[str, torch.Tensor]:
        label = torch.randint(0, classes, (n,), generator=gen)
        enc = encode_captions([[f"w{int(c)}/NOUN"] for c in label], vocab, max_words=3)
        motion = torch.randn(n, 8, 12, generator=gen) * 0.3
        motion[..., :8] += patterns[label].unsqueeze(1)
        return {
            "word_ids": enc.word_ids,
            "pos_onehot": enc.pos_onehot,
            "text_lengths": enc.lengths,
            "motion": motion,
            "motion_lengths": torch.full((n,), 8),
        }

    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(150):
        loss = model.training_loss(sample(32), generator=gen)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    metric = RPrecision(group_size=32, seed=0)
    with torch.no_grad():
        test = sample(256)
        text, motion = model(test)
    metric.update(text, motion)
    top3 = metric.compute()[2].item()
    # Chance is 3/32; with 32 pairs over 8 classes ~4 share each caption's class, so a perfect
    # class-level match gives ~3/4 at Top-3.
    assert top3 > 0.4, top3
