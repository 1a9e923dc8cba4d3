import json

import numpy as np
import pytest
import torch
from lm_testing import CODEBOOK, tiny_vocab

from mgpt.lm.vocab import MASKED_CODE, MOTION_END, MOTION_START, MotionVocab, VocabError, motion_token


@pytest.fixture(scope="module")
def vocab() -> MotionVocab:
    return tiny_vocab()


def test_t5_id_layout_and_token_classes(vocab):
    assert (vocab.pad_id, vocab.eos_id, vocab.tokenizer.unk_token_id) == (0, 1, 2)
    assert len(vocab.sentinel_ids) == 100 and len(set(vocab.sentinel_ids)) == 100
    motion = set(range(vocab.motion_offset, vocab.motion_ids_end))
    assert len(motion) == CODEBOOK
    specials = {vocab.motion_start_id, vocab.motion_end_id, vocab.mask_id}
    assert not motion & set(vocab.sentinel_ids) and not motion & specials and len(specials) == 3
    assert max(motion | specials | set(vocab.sentinel_ids)) == len(vocab) - 1
    assert vocab.tokenizer.convert_ids_to_tokens(vocab.codes_to_ids([5]))[0] == motion_token(5)


def test_codes_ids_round_trip_and_range_errors(vocab):
    codes = list(range(CODEBOOK))[::-1]
    ids = vocab.codes_to_ids(codes)
    assert ids == [vocab.motion_offset + c for c in codes]
    assert vocab.ids_to_codes(ids) == codes
    assert vocab.ids_to_codes(torch.tensor(ids)) == codes
    assert vocab.codes_to_ids(np.array([0, 3], dtype=np.int32)) == [vocab.motion_offset, vocab.motion_offset + 3]
    for bad in ([CODEBOOK], [-1], [0, CODEBOOK + 7]):
        with pytest.raises(VocabError, match="outside"):
            vocab.codes_to_ids(bad)
    for bad in ([vocab.motion_offset - 1], [vocab.motion_ids_end], [vocab.motion_start_id], [vocab.eos_id]):
        with pytest.raises(VocabError, match="not motion tokens"):
            vocab.ids_to_codes(bad)
    with pytest.raises(VocabError, match="integers"):
        vocab.codes_to_ids([1.5])


def test_motion_string_tokenizes_back_to_the_codes(vocab):
    rng = np.random.default_rng(0)
    for _ in range(20):
        codes = rng.integers(0, CODEBOOK, int(rng.integers(1, 30))).tolist()
        text = "describe this: " + vocab.motion_to_string(codes) + " please"
        assert vocab.motion_to_string(codes).startswith(MOTION_START) and text.count(MOTION_END) == 1
        parsed = vocab.parse(vocab.encode(text))
        assert parsed.codes == codes and parsed.well_formed and parsed.has_motion
        assert parsed.text == "describe this: please"
    masked = [1, 2, MASKED_CODE, MASKED_CODE, 7]
    assert vocab.parse(vocab.encode(vocab.motion_to_string(masked))).codes == masked


def test_parse_repairs_are_reported_never_silent(vocab):
    som, eom, eos = vocab.motion_start_id, vocab.motion_end_id, vocab.eos_id
    c = vocab.codes_to_ids([3, 4, 5])
    text_id = vocab.encode("walk", add_eos=False)[-1]
    good = vocab.parse([0, som, *c, eom, eos, 0, 0])
    assert good.codes == [3, 4, 5] and good.well_formed
    cases = {
        "without <motion_end>": [som, *c],
        "text token inside": [som, c[0], text_id, c[1], eom],
        "before <motion_start>": [c[0], som, c[1], eom],
        "after <motion_end>": [som, c[0], eom, c[1]],
        "extra <motion_start>": [som, c[0], som, eom],
        "outside the vocabulary": [som, c[0], len(vocab) + 5, eom],
    }
    for issue, ids in cases.items():
        parsed = vocab.parse(ids)
        assert any(issue in i for i in parsed.issues), (issue, parsed)
    assert vocab.parse([som, c[0], eom, eos, c[1]]).well_formed  # everything after eos is ignored
    empty = vocab.parse([])
    assert empty.codes == [] and empty.text == "" and not empty.has_motion


def test_save_and_load_round_trip(vocab, tmp_path):
    text = "a man walks " + vocab.motion_to_string([0, 9, MASKED_CODE, CODEBOOK - 1]) + " <extra_id_3> then stops"
    vocab.save_pretrained(tmp_path / "v")
    again = MotionVocab.from_pretrained(tmp_path / "v")
    assert again.encode(text) == vocab.encode(text)
    assert (len(again), again.motion_offset) == (len(vocab), vocab.motion_offset)
    assert again.sentinel_ids == vocab.sentinel_ids
    meta = json.loads((tmp_path / "v" / "motion_vocab.json").read_text())
    meta["motion_offset"] += 1
    (tmp_path / "v" / "motion_vocab.json").write_text(json.dumps(meta))
    with pytest.raises(VocabError, match="motion_offset"):
        MotionVocab.from_pretrained(tmp_path / "v")
    with pytest.raises(VocabError, match="not a saved MotionVocab"):
        MotionVocab.from_pretrained(tmp_path)


def test_refuses_a_tokenizer_extended_for_another_codebook(vocab):
    with pytest.raises(VocabError, match="another codebook size"):
        MotionVocab(vocab.tokenizer, CODEBOOK + 8)
    # The same size re-uses the tokens already there.
    assert MotionVocab(vocab.tokenizer, CODEBOOK).motion_offset == vocab.motion_offset


def test_trained_vocabulary_spells_every_number(vocab):
    # The templates hold {frames}/{seconds} placeholders, so digits come from required_chars.
    ids = vocab.encode("it lasts 1234567890 frames, or 61.7 seconds", add_eos=False)
    assert vocab.tokenizer.unk_token_id not in ids
    assert vocab.decode_text(ids) == "it lasts 1234567890 frames, or 61.7 seconds"


def test_encode_gives_the_transformers_tokenizers_ids(vocab):
    texts = [
        "a person walks forward and turns left.",
        "",
        "  spaced   out  ",
        "Ünïcödé ✓ text",
        vocab.motion_to_string([1, 2, 3, 0]),
        "<extra_id_0> hello <extra_id_1> 12 steps",
        "caption then " + vocab.motion_to_string([5, MASKED_CODE, 6]) + " more",
    ]
    for add_eos in (True, False):
        for text in texts:
            assert vocab.encode(text, add_eos=add_eos) == list(
                vocab.tokenizer(text, add_special_tokens=add_eos).input_ids
            )
