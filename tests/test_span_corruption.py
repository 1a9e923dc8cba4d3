import numpy as np
import pytest
import torch
from lm_testing import CAPTIONS, tiny_model, tiny_vocab

from mgpt.lm.config import LMConfig, SpanCorruptionConfig
from mgpt.lm.examples import IGNORE_INDEX, ExampleTooLongError, collate, span_corruption_example
from mgpt.lm.span_corruption import SpanCorruptionError, corrupt, noise_mask, reconstruct
from mgpt.lm.templates import TemplateSample


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


def _sequences(vocab, rng, n):
    """Motion-only, text-only and mixed id sequences of varied lengths."""
    out = []
    for i in range(n):
        codes = rng.integers(0, vocab.codebook_size, int(rng.integers(2, 60))).tolist()
        caption = CAPTIONS[i % len(CAPTIONS)]
        kind = i % 3
        if kind == 0:
            out.append(vocab.encode(vocab.motion_to_string(codes), add_eos=False))
        elif kind == 1:
            out.append(vocab.encode(caption, add_eos=False))
        else:
            out.append(vocab.encode(f"{caption} {vocab.motion_to_string(codes)}", add_eos=False))
    return out


def test_inputs_and_targets_reconstruct_the_sequence(vocab):
    rng = np.random.default_rng(0)
    for ids in _sequences(vocab, rng, 300):
        pair = corrupt(ids, vocab.sentinel_ids, rng=rng)
        assert reconstruct(pair.inputs, pair.targets, vocab.sentinel_ids) == ids
        # Each span shrinks to one sentinel in the inputs.
        assert len(pair.inputs) == len(ids) - pair.noise_mask.sum() + pair.num_spans


def test_sentinels_are_in_order_in_inputs_and_targets(vocab):
    rng = np.random.default_rng(1)
    sentinels = set(vocab.sentinel_ids)
    for ids in _sequences(vocab, rng, 100):
        pair = corrupt(ids, vocab.sentinel_ids, rng=rng)
        n = pair.num_spans
        assert [t for t in pair.inputs if t in sentinels] == vocab.sentinel_ids[:n]
        assert [t for t in pair.targets if t in sentinels] == vocab.sentinel_ids[: n + 1]
        assert pair.targets[0] == vocab.sentinel_ids[0] and pair.targets[-1] == vocab.sentinel_ids[n]


def test_noise_fraction_and_span_length_match_the_config():
    rng = np.random.default_rng(2)
    cfg = SpanCorruptionConfig()
    fractions, span_lengths = [], []
    for _ in range(2000):
        length = int(rng.integers(20, 200))
        mask = noise_mask(length, cfg, rng)
        assert mask.sum() == round(length * 0.15) and not mask[0]
        fractions.append(mask.mean())
        starts = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int)])) == 1)
        span_lengths.append(mask.sum() / len(starts))
    assert abs(np.mean(fractions) - 0.15) < 0.005
    assert abs(np.mean(span_lengths) - 3.0) < 0.35
    dense = SpanCorruptionConfig(noise_density=0.5, mean_span_length=5)
    assert abs(np.mean([noise_mask(100, dense, rng).mean() for _ in range(200)]) - 0.5) < 0.01


def test_seeded_and_reproducible():
    ids = list(range(10, 90))
    sentinels = list(range(1000, 900, -1))
    a, b = corrupt(ids, sentinels, rng=7), corrupt(ids, sentinels, rng=7)
    assert a.inputs == b.inputs and a.targets == b.targets
    others = {tuple(corrupt(ids, sentinels, rng=s).inputs) for s in range(20)}
    assert len(others) > 10


def test_bad_input_is_refused():
    sentinels = list(range(1000, 990, -1))
    with pytest.raises(SpanCorruptionError, match="at least 2"):
        corrupt([5], sentinels)
    with pytest.raises(SpanCorruptionError, match="already contains"):
        corrupt([5, 6, 1000, 7], sentinels)
    with pytest.raises(SpanCorruptionError, match="sentinels"):
        corrupt(list(range(400)), sentinels)
    with pytest.raises(SpanCorruptionError, match="noise_density"):
        corrupt(list(range(20)), sentinels, SpanCorruptionConfig(noise_density=1.5))


def test_span_corruption_examples_and_collation_feed_the_model(vocab):
    rng = np.random.default_rng(3)
    cfg = LMConfig(preset="tiny")
    sample = TemplateSample(CAPTIONS[0], rng.integers(0, vocab.codebook_size, 30).tolist(), 120)
    examples = [span_corruption_example(sample, vocab, cfg, rng, source) for source in ("motion", "text", "mixed")]
    whole = vocab.encode(f"{CAPTIONS[0]} {vocab.motion_to_string(sample.codes)}", add_eos=False)
    mixed = examples[2]
    assert mixed.input_ids[-1] == mixed.labels[-1] == vocab.eos_id
    assert reconstruct(mixed.input_ids[:-1], mixed.labels[:-1], vocab.sentinel_ids) == whole
    batch = collate(examples, vocab.pad_id)
    lengths = [len(e.input_ids) for e in examples]
    assert batch["attention_mask"].sum(1).tolist() == lengths
    assert (batch["labels"] == IGNORE_INDEX).sum() == sum(batch["labels"].shape[1] - len(e.labels) for e in examples)
    loss = tiny_model(vocab)(**batch).loss
    assert torch.isfinite(loss)
    with pytest.raises(ExampleTooLongError, match="max_source_len"):
        span_corruption_example(sample, vocab, LMConfig(max_source_len=10), rng, "motion")
