"""The LM stages' per-example shortcuts give exactly what the plain computations give: the
vectorised collate, the objective/task draw from a precomputed table, motion strings and motion
ids built without the tokenizer (so the stages train on the same batches as before)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lm_testing import CODEBOOK, tiny_vocab

from mgpt.data.sampler import choice_cdf, choice_from_cdf
from mgpt.lm.config import LMConfig, SpanCorruptionConfig
from mgpt.lm.examples import IGNORE_INDEX, Seq2SeqExample, collate, span_corruption_example
from mgpt.lm.span_corruption import corrupt
from mgpt.lm.templates import TemplateError, TemplateSample, fill, load_templates, split_for_task
from mgpt.lm.vocab import MASKED_CODE, MOTION_END, MOTION_START, VocabError
from mgpt.stages.token_data import _splits, known_tasks


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


def per_row_collate(examples, pad_id):
    """The plain collate: a tensor per row copied into the padded batch."""
    width_in, width_out = max(len(e.input_ids) for e in examples), max(len(e.labels) for e in examples)
    input_ids = torch.full((len(examples), width_in), pad_id, dtype=torch.long)
    attention_mask = torch.zeros((len(examples), width_in), dtype=torch.long)
    labels = torch.full((len(examples), width_out), IGNORE_INDEX, dtype=torch.long)
    for row, e in enumerate(examples):
        input_ids[row, : len(e.input_ids)] = torch.tensor(e.input_ids)
        attention_mask[row, : len(e.input_ids)] = 1
        labels[row, : len(e.labels)] = torch.tensor(e.labels)
    return {"input_ids": input_ids, "attention_mask": attention_mask, "labels": labels}


def test_the_collate_equals_padding_row_by_row():
    rng = np.random.default_rng(0)
    for size in (1, 2, 7, 32):
        examples = [
            Seq2SeqExample(
                rng.integers(3, 500, int(rng.integers(1, 40))).tolist(),
                rng.integers(3, 500, int(rng.integers(1, 25))).tolist(),
                "t2m",
            )
            for _ in range(size)
        ]
        got, want = collate(examples, pad_id=0), per_row_collate(examples, pad_id=0)
        for key in want:
            assert got[key].dtype == torch.long and torch.equal(got[key], want[key]), key


def test_the_table_draw_is_generator_choice_draw_for_draw():
    for p in ([1.0], [0.2, 0.8], [1, 1, 1, 0, 1], [3, 0, 0, 1, 2, 5, 0.5]):
        probs = np.asarray(p, dtype=float) / np.sum(p)
        cdf = choice_cdf(probs)
        for seed in range(2000):
            plain, table = np.random.default_rng([seed, 1, 2]), np.random.default_rng([seed, 1, 2])
            assert choice_from_cdf(table, cdf) == int(plain.choice(len(probs), p=probs))
            assert table.random() == plain.random()  # the generator is left in the same state


def test_motion_strings_and_ids_are_the_tokenizers(vocab):
    rng = np.random.default_rng(1)
    for _ in range(50):
        codes = rng.integers(0, CODEBOOK, int(rng.integers(0, 40)))
        tokens = vocab.tokenizer.convert_ids_to_tokens(vocab.codes_to_ids(codes))
        assert vocab.motion_to_string(codes) == MOTION_START + "".join(tokens) + MOTION_END
        assert vocab.motion_ids(codes) == vocab.encode(vocab.motion_to_string(codes), add_eos=False)
    masked = vocab.motion_to_string([3, MASKED_CODE, 4])
    start, end, (three, four) = vocab.motion_start_id, vocab.motion_end_id, vocab.codes_to_ids([3, 4])
    assert vocab.encode(masked, add_eos=False) == [start, three, vocab.mask_id, four, end]
    for bad in ([CODEBOOK], [0, -2]):
        with pytest.raises(VocabError, match="outside"):
            vocab.motion_to_string(bad)
        with pytest.raises(VocabError, match="outside"):
            vocab.motion_ids(bad)


def test_texts_with_motion_strings_get_the_tokenizers_ids(vocab):
    """encode writes a motion string's ids itself and sends only the text around it through the
    tokenizer: every template of every task, filled with captions, lengths and (masked) codes,
    and texts made to sit motion strings against every kind of neighbour."""
    backend = vocab.tokenizer.backend_tokenizer
    rng = np.random.default_rng(4)
    texts = []
    for split in ("train", "heldout"):
        for task, templates in load_templates(split).items():
            for template in templates:
                for caption in ("a person walks forward.", "  someone waves, then bows!  ", "déjà vu: a café walk"):
                    codes = rng.integers(0, CODEBOOK, int(rng.integers(4, 40)))
                    sample = TemplateSample(
                        caption=caption, codes=codes, num_frames=len(codes) * 4, fps=20.0, frames_per_code=4
                    )
                    try:
                        texts += fill(task, template.template_id, sample, vocab, split, rng=rng)
                    except TemplateError:
                        continue
    motion = vocab.motion_to_string([1, MASKED_CODE, 2])
    texts += [
        motion,
        f"x{motion}y",
        f"{motion}.{motion}",
        f"  {motion}  ",
        f"a <motion_id_3> in text, then {motion}",
        f"{MOTION_START} alone",
        f"{MOTION_START}<motion_id_{CODEBOOK}>{MOTION_END} names a code past the codebook",
        f"{MOTION_START}<motion_id_01>{MOTION_END}",
        f"{MOTION_START}{MOTION_END}",
        f"caption</s>{motion}",
    ]
    assert sum(MOTION_START in t for t in texts) > 100
    for text in texts:
        for eos in (True, False):
            assert vocab.encode(text, add_eos=eos) == backend.encode(text, add_special_tokens=eos).ids, text


def test_span_corruption_of_the_motion_corrupts_the_tokenized_motion_string(vocab):
    lm = LMConfig(preset="tiny")
    codes = np.random.default_rng(2).integers(0, CODEBOOK, 30)
    sample = TemplateSample(caption="a person waves", codes=codes, num_frames=120, fps=20.0, frames_per_code=4)
    for seed in range(20):
        got = span_corruption_example(sample, vocab, lm, np.random.default_rng(seed), source="motion")
        ids = vocab.encode(vocab.motion_to_string(codes), add_eos=False)
        want = corrupt(ids, vocab.sentinel_ids, lm.span_corruption, np.random.default_rng(seed))
        assert got.input_ids == want.inputs + [vocab.eos_id] and got.labels == want.targets + [vocab.eos_id]


def test_whether_a_task_splits_the_codes_depends_on_their_number_only():
    rng = np.random.default_rng(3)
    for task in known_tasks():
        for n in range(0, 12):
            codes = rng.integers(0, CODEBOOK, n).tolist()
            try:
                source, target = split_for_task(task, codes)
                plain = n > 0 and bool(source) and bool(target)
            except TemplateError:
                plain = False
            assert _splits(task, n) == plain, (task, n)


def numpy_corrupt(ids, sentinel_ids, cfg, rng):
    """The array version of span corruption (the plain computation the list version replaced)."""

    def partition(total, parts):
        cuts = np.sort(rng.choice(np.arange(1, total), size=parts - 1, replace=False)) if parts > 1 else np.zeros(0)
        return np.diff(np.concatenate([[0], cuts, [total]])).astype(int)

    arr = np.asarray(ids, dtype=np.int64)
    num_noise = int(min(max(round(len(arr) * cfg.noise_density), 1), len(arr) - 1))
    num_spans = min(max(1, int(round(num_noise / cfg.mean_span_length))), num_noise, len(arr) - num_noise)
    noise, clean = partition(num_noise, num_spans), partition(len(arr) - num_noise, num_spans)
    mask = np.repeat(np.tile([False, True], num_spans), np.stack([clean, noise], axis=1).reshape(-1))
    mask = np.roll(mask, -(int(rng.integers(0, clean[0])) if clean[0] > 1 else 0))
    starts = np.flatnonzero(mask & ~np.concatenate([[False], mask[:-1]]))
    is_start = np.zeros(len(arr), dtype=bool)
    is_start[starts] = True
    span_sentinel = np.asarray(sentinel_ids, dtype=np.int64)[np.cumsum(is_start) - 1]
    inputs = np.where(is_start, span_sentinel, arr)[~mask | is_start].tolist()
    targets = np.insert(arr[mask], (np.cumsum(mask) - 1)[starts], span_sentinel[starts]).tolist()
    return inputs, targets + [int(sentinel_ids[len(starts)])], mask


def test_span_corruption_equals_the_array_computation_draw_for_draw():
    sentinels = list(range(1000, 1100))
    for density, span in ((0.15, 3.0), (0.5, 1.0), (0.3, 5.0)):
        cfg = SpanCorruptionConfig(noise_density=density, mean_span_length=span)
        for length in (2, 3, 5, 17, 60, 150):
            for seed in range(30):
                ids = np.random.default_rng(seed).integers(3, 900, length).tolist()
                got = corrupt(ids, sentinels, cfg, np.random.default_rng([seed, length]))
                inputs, targets, mask = numpy_corrupt(ids, sentinels, cfg, np.random.default_rng([seed, length]))
                assert (got.inputs, got.targets) == (inputs, targets)
                assert np.array_equal(got.noise_mask, mask)
