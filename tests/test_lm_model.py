import pytest
import torch
from lm_testing import tiny_model, tiny_vocab
from transformers import T5ForConditionalGeneration

from mgpt.lm.config import LMConfig
from mgpt.lm.model import LMBuildError, build_model, check_precision, count_parameters, preset_config
from mgpt.lm.text_tokenizer import TextTokenizerError, train_sentencepiece_tokenizer
from mgpt.lm.vocab import MotionVocab

T5_VOCAB = 32128  # T5's padded vocabulary, the one the paper's sizes are counted with


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


@pytest.mark.parametrize(("preset", "millions"), [("small", 60), ("base", 220)])
def test_preset_sizes_match_the_paper(preset, millions):
    n = count_parameters(preset_config(preset, T5_VOCAB))
    assert abs(n / (millions * 1e6) - 1) < 0.03, n
    assert count_parameters(preset_config("large", T5_VOCAB)) > 700e6


@pytest.mark.parametrize("variant", [{}, {"feed_forward_proj": "gated-gelu", "tie_word_embeddings": False}])
def test_parameter_count_from_config_is_exact(vocab, variant):
    cfg = LMConfig(preset="tiny", **variant)
    model = build_model(cfg, vocab)
    assert model.config.vocab_size == len(vocab)
    assert count_parameters(model.config) == sum(p.numel() for p in model.parameters())


def test_save_load_round_trip_gives_the_same_logits(vocab, tmp_path):
    model = tiny_model(vocab)
    ids = torch.tensor([vocab.encode("a person jumps " + vocab.motion_to_string([1, 2, 3]))])
    labels = torch.tensor([vocab.encode(vocab.motion_to_string([4, 5]))])
    before = model(input_ids=ids, labels=labels).logits
    model.save_pretrained(tmp_path / "m")
    again = T5ForConditionalGeneration.from_pretrained(tmp_path / "m").eval()
    assert torch.equal(again(input_ids=ids, labels=labels).logits, before)


def test_pretrained_folder_is_extended_and_resized(tmp_path):
    # A stand-in for a local Flan-T5 folder: a plain T5 text tokenizer and a model of its size
    # (padded beyond the tokenizer, as T5's 32128 rows are beyond its 32100 tokens).
    text_tok = train_sentencepiece_tokenizer(["a man walks", "a person jumps 12 times"], vocab_size=60)
    folder = tmp_path / "flan"
    T5ForConditionalGeneration(preset_config("tiny", len(text_tok) + 5)).save_pretrained(folder)
    text_tok.save_pretrained(folder)
    vocab = MotionVocab.from_pretrained_t5(folder, codebook_size=40)
    assert len(vocab) == len(text_tok) + 40 + 3
    assert vocab.sentinel_ids == text_tok.convert_tokens_to_ids([f"<extra_id_{i}>" for i in range(100)])
    model = build_model(LMConfig(preset="tiny", pretrained=str(folder)), vocab)
    assert model.get_input_embeddings().weight.shape[0] == len(vocab) == model.config.vocab_size
    with pytest.raises(LMBuildError, match="cannot load"):
        build_model(LMConfig(pretrained=str(tmp_path / "absent")), vocab)
    with pytest.raises(TextTokenizerError, match="cannot load"):
        MotionVocab.from_pretrained_t5(tmp_path / "absent", codebook_size=4)


def test_precision_and_preset_errors():
    for ok in ("bf16-mixed", "bf16-true", "32-true", 32):
        check_precision(ok)
    for bad in ("16-mixed", "16-true", 16, "fp16"):
        with pytest.raises(LMBuildError, match="float16"):
            check_precision(bad)
    with pytest.raises(LMBuildError, match="unknown LM preset"):
        preset_config("huge", 100)
