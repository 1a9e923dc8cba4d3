import re
from pathlib import Path

import pytest
import torch
from lm_testing import tiny_vocab
from transformers import T5ForConditionalGeneration

from mgpt.lm.config import LMConfig
from mgpt.lm.model import LMBuildError, build_model, check_precision, check_start, new_model
from mgpt.lm.presets import PRESETS, T5_EMBEDDING_ROWS, count_parameters, parameter_table, preset_config
from mgpt.lm.text_tokenizer import TextTokenizerError, train_sentencepiece_tokenizer
from mgpt.lm.vocab import MotionVocab

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


@pytest.mark.parametrize("preset", list(PRESETS))
def test_parameter_count_is_the_built_models(preset):
    # Built on the meta device: the shapes without the memory (the large presets hold 740M+).
    with torch.device("meta"):
        model = new_model(preset, 32615)
    assert count_parameters(preset, 32615) == sum(p.numel() for p in model.parameters())
    untied = not PRESETS[preset].tie_word_embeddings
    assert (model.lm_head.weight is not model.shared.weight) == untied
    assert model.encoder.embed_tokens.weight is model.shared.weight
    assert model.config.is_gated_act == untied


@pytest.mark.parametrize(
    ("preset", "millions"),
    [
        ("t5-small", 60),
        ("t5-base", 220),
        ("t5-large", 770),
        ("flan-t5-small", 77),
        ("flan-t5-base", 248),
        ("flan-t5-large", 783),
    ],
)
def test_preset_sizes_match_the_published_ones(preset, millions):
    # The paper's 60M / 220M / 770M for T5 v1.0; Flan-T5's model cards for v1.1.
    assert abs(count_parameters(preset, T5_EMBEDDING_ROWS) / (millions * 1e6) - 1) < 0.05


def test_the_readme_table_is_the_computed_one():
    rows = {name: (backbone, extended) for name, _, backbone, extended in parameter_table(512 + 3)}
    text = README.read_text()
    for name, (backbone, extended) in rows.items():
        line = next(line for line in text.splitlines() if line.startswith(f"| `{name}` |"))
        assert re.findall(r"\| ([\d.]+)M ", line + " ") == [f"{backbone / 1e6:.1f}", f"{extended / 1e6:.1f}"], line


def test_flan_presets_are_untied_and_gated_and_keep_their_output_layer_through_save_load(vocab, tmp_path):
    model = new_model("flan-t5-tiny", len(vocab)).eval()
    assert model.lm_head.weight is not model.shared.weight
    assert not torch.equal(model.lm_head.weight, model.shared.weight)
    model.save_pretrained(tmp_path)
    again = T5ForConditionalGeneration.from_pretrained(tmp_path).eval()
    assert torch.equal(again.lm_head.weight, model.lm_head.weight)
    assert again.lm_head.weight is not again.shared.weight
    ids = torch.tensor([vocab.encode("a person jumps")])
    assert torch.equal(again(input_ids=ids, labels=ids).logits, model(input_ids=ids, labels=ids).logits)


def _folder(tmp_path, preset="tiny"):
    # A stand-in for a local T5 folder: a T5 text tokenizer and a model padded beyond it, as T5's
    # 32128 rows are beyond its 32100 tokens.
    text_tok = train_sentencepiece_tokenizer(["a man walks", "a person jumps 12 times"], vocab_size=60)
    folder = tmp_path / "t5"
    T5ForConditionalGeneration(preset_config(preset, len(text_tok) + 5)).save_pretrained(folder)
    text_tok.save_pretrained(folder)
    return folder, text_tok


def test_pretrained_folder_is_extended_and_resized(tmp_path):
    folder, text_tok = _folder(tmp_path)
    vocab = MotionVocab.from_pretrained_t5(folder, codebook_size=40)
    assert len(vocab) == len(text_tok) + 40 + 3
    assert vocab.sentinel_ids == text_tok.convert_tokens_to_ids([f"<extra_id_{i}>" for i in range(100)])
    model = build_model(LMConfig(preset="tiny", pretrained=str(folder)), vocab)
    assert model.get_input_embeddings().weight.shape[0] == len(vocab) == model.config.vocab_size
    # Tied (T5 v1.0): every new row is the mean of the text rows.
    rows = model.get_input_embeddings().weight
    assert torch.allclose(rows[vocab.motion_offset :], rows[: vocab.motion_offset].mean(0).expand(43, -1))
    with pytest.raises(LMBuildError, match="no config.json"):
        build_model(LMConfig(preset="tiny", pretrained=str(tmp_path / "absent")), vocab)
    with pytest.raises(TextTokenizerError, match="cannot load"):
        MotionVocab.from_pretrained_t5(tmp_path / "absent", codebook_size=4)


def test_a_pretrained_folder_of_another_architecture_is_refused(tmp_path):
    folder, _ = _folder(tmp_path, "tiny")
    vocab = MotionVocab.from_pretrained_t5(folder, codebook_size=8)
    with pytest.raises(LMBuildError, match="is not a flan-t5-tiny model: d_ff=128 .*feed_forward_proj=relu") as err:
        build_model(LMConfig(preset="flan-t5-tiny", pretrained=str(folder)), vocab)
    assert "\n" not in str(err.value)


def test_paper_size_presets_need_a_pretrained_folder_or_an_explicit_none(tmp_path):
    with pytest.raises(LMBuildError, match="model.lm.pretrained=none") as err:
        check_start(LMConfig(preset="flan-t5-base"))
    assert "\n" not in str(err.value)
    assert check_start(LMConfig(preset="flan-t5-base", pretrained="none")) == {"lm_start": "random"}
    assert check_start(LMConfig(preset="tiny")) == {"lm_start": "random"}
    assert check_start(LMConfig(preset="t5-small", pretrained=str(tmp_path))) == {
        "lm_start": "pretrained",
        "folder": str(tmp_path.resolve()),
    }
    with pytest.raises(LMBuildError, match="unknown LM preset"):
        check_start(LMConfig(preset="huge"))


def test_precision_and_preset_errors():
    for ok in ("bf16-mixed", "bf16-true", "32-true", 32):
        check_precision(ok)
    for bad in ("16-mixed", "16-true", 16, "fp16"):
        with pytest.raises(LMBuildError, match="float16"):
            check_precision(bad)
    with pytest.raises(LMBuildError, match="unknown LM preset"):
        preset_config("huge", 100)


def _dropouts(model):
    from transformers.models.t5.modeling_t5 import T5Attention

    hidden = {m.p for m in model.modules() if isinstance(m, torch.nn.Dropout)}
    attention = {m.dropout for m in model.modules() if isinstance(m, T5Attention)}
    return hidden, attention


def test_both_dropouts_follow_the_config_for_fresh_and_pretrained_starts(vocab, tmp_path):
    fresh = build_model(LMConfig(preset="tiny", dropout_rate=0.1, attention_dropout_rate=0.0), vocab)
    assert _dropouts(fresh) == ({0.1}, {0.0})
    assert _dropouts(build_model(LMConfig(preset="tiny", dropout_rate=0.2), vocab)) == ({0.2}, {0.2})
    # A checkpoint saved with dropout 0.1 everywhere, started with model.lm.dropout_rate=0: its
    # attention layers keep a float of their own, which must be reset too.
    folder, _ = _folder(tmp_path)
    grown = MotionVocab.from_pretrained_t5(folder, codebook_size=8)
    started = build_model(LMConfig(preset="tiny", pretrained=str(folder), dropout_rate=0.0), grown)
    assert _dropouts(started) == ({0.0}, {0.0})
    ids = torch.tensor([grown.encode("a man walks")])
    assert started.training
    assert torch.equal(started(input_ids=ids, labels=ids).loss, started(input_ids=ids, labels=ids).loss)
    with pytest.raises(LMBuildError, match="attention_dropout_rate must be in"):
        build_model(LMConfig(preset="tiny", attention_dropout_rate=1.0), vocab)
