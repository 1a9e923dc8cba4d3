"""The lean decode loop gives generate()'s tokens: greedy token for token, sampling the same
seeded draws, for every task, batches of prompts of different lengths, both T5 families."""

import numpy as np
import pytest
import torch
from lm_testing import tiny_vocab
from transformers import GenerationConfig, LogitsProcessorList

from mgpt.lm.config import DecodingConfig, LMConfig
from mgpt.lm.constraints import TaskConstraintProcessor
from mgpt.lm.generate import GenerationError, GenerationRequest, MotionGenerator
from mgpt.lm.lean_decode import LeanDecodeError, LeanDecoder, Sampling
from mgpt.lm.model import build_model
from mgpt.lm.templates import task_names


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


def _model(vocab, preset="tiny", seed=0, spiky=False):
    torch.manual_seed(seed)
    model = build_model(LMConfig(preset=preset, dropout_rate=0.0), vocab).eval()
    if spiky:
        with torch.no_grad():
            model.shared.weight.mul_(20.0)
    return model


def _requests(copies, seed=0):
    """Every task, `copies` times, with input motions and lengths that differ, so prompts of one
    batch have different lengths (padding) and answers end at different steps."""
    rng = np.random.default_rng(seed)
    out = []
    for task in task_names():
        for i in range(copies):
            codes = rng.integers(0, 24, int(rng.integers(3, 14))).tolist()
            frames = int(rng.integers(8, 41))
            out.append(
                GenerationRequest(
                    task,
                    caption=["a man walks", "someone jumps high twice"][i % 2],
                    codes=codes,
                    num_frames=frames,
                    template_id=i,
                )
            )
    return out


def _both(model, vocab, requests, cfg):
    lean = MotionGenerator(model, vocab, decoder="lean").generate(requests, cfg)
    reference = MotionGenerator(model, vocab, decoder="generate").generate(requests, cfg)
    return [r.token_ids for r in lean], [r.token_ids for r in reference]


@pytest.mark.parametrize("preset", ["tiny", "flan-t5-tiny"])
@pytest.mark.parametrize("spiky", [False, True])
def test_greedy_gives_generates_tokens(vocab, preset, spiky):
    model = _model(vocab, preset, seed=1, spiky=spiky)
    requests = _requests(copies=3)
    # One mixed batch (text and motion rows together: the full output layer) ...
    lean, reference = _both(
        model, vocab, requests, DecodingConfig(mode="greedy", max_new_tokens=12, max_motion_codes=9)
    )
    assert lean == reference
    # ... and batches of motion answers only (the output layer's motion rows).
    motion = [r for r in requests if r.task in ("t2m", "t2m_frames", "prediction", "inbetween", "random_motion")]
    lean, reference = _both(model, vocab, motion, DecodingConfig(mode="greedy", max_motion_codes=9))
    assert lean == reference and len(lean) == len(motion)


@pytest.mark.parametrize(
    "settings",
    [dict(), dict(temperature=0.7), dict(top_k=5), dict(top_p=0.8), dict(temperature=1.5, top_k=20, top_p=0.9)],
)
def test_sampling_draws_what_generate_draws_for_a_seed(vocab, settings):
    model = _model(vocab, "tiny", seed=2)
    requests = _requests(copies=2, seed=3)
    for seed in range(3):
        cfg = DecodingConfig(mode="sample", seed=seed, max_new_tokens=10, max_motion_codes=9, **settings)
        lean, reference = _both(model, vocab, requests, cfg)
        assert lean == reference, (settings, seed)
    # The paper's per-task decoding (motions sampled with top-k 50, text greedy) too.
    lean, reference = _both(model, vocab, requests, DecodingConfig(seed=7, max_new_tokens=10))
    assert lean == reference
    assert len({tuple(t) for t in lean}) > len(task_names())  # the draws really vary


def test_decode_matches_generate_on_raw_tensors(vocab):
    """Shape included: rows that finish early are padded and the loop stops when all have
    finished, as generate() does."""
    model = _model(vocab, "tiny", seed=4)
    prompts = ["a man walks", "generate a motion of someone jumping high twice and then sitting down"]
    batch = vocab.tokenizer(prompts, padding=True, return_tensors="pt")
    proc = TaskConstraintProcessor(
        vocab, model.config.vocab_size, torch.tensor([True, True]), torch.tensor([1, 2]), torch.tensor([3, 8])
    )
    out = LeanDecoder(model).decode(batch.input_ids, batch.attention_mask, proc, max_new_tokens=11)
    config = GenerationConfig(
        do_sample=False,
        max_new_tokens=11,
        pad_token_id=vocab.pad_id,
        eos_token_id=vocab.eos_id,
        decoder_start_token_id=model.config.decoder_start_token_id,
    )
    ref = model.generate(**batch, generation_config=config, logits_processor=LogitsProcessorList([proc]))
    assert out.tolist() == ref.tolist()
    assert out.shape[1] <= 12 and (out == vocab.eos_id).sum() == 2


def test_lean_decoder_refuses_what_it_does_not_serve(vocab):
    with pytest.raises(LeanDecodeError, match="T5ForConditionalGeneration"):
        LeanDecoder(torch.nn.Linear(2, 2))
    with pytest.raises(GenerationError, match="decoder must be one of"):
        MotionGenerator(_model(vocab), vocab, decoder="fast")
    model = _model(vocab)
    batch = vocab.tokenizer(["a man walks"], return_tensors="pt")
    proc = TaskConstraintProcessor(
        vocab, model.config.vocab_size, torch.tensor([True, False]), torch.tensor([1, 1]), torch.tensor([3, 3])
    )
    with pytest.raises(LeanDecodeError, match="2 rows"):
        LeanDecoder(model).decode(batch.input_ids, batch.attention_mask, proc, 5, Sampling())


@pytest.mark.slow
def test_compiled_step_gives_generates_tokens(vocab):
    """The torch.compile path (fixed-shape step over the whole cache, future positions masked)
    answers as generate() does, greedy and seeded sampling, in a padded batch whose rows finish
    at different steps; one (batch, cache length) so one compile serves every call."""
    model = _model(vocab, "tiny", seed=5)
    requests = [r for r in _requests(copies=1, seed=6) if r.task in ("t2m", "t2m_frames", "prediction")]
    compiled = MotionGenerator(model, vocab, compile_decoder=True)
    reference = MotionGenerator(model, vocab, decoder="generate")
    for cfg in (
        DecodingConfig(mode="greedy", max_motion_codes=9),
        DecodingConfig(mode="sample", seed=3, top_k=5, max_motion_codes=9),
    ):
        lean = [r.token_ids for r in compiled.generate(requests, cfg)]
        assert lean == [r.token_ids for r in reference.generate(requests, cfg)], cfg


def test_a_changed_model_is_decoded_as_it_is_now(vocab):
    """The decoder keeps its laid-out copy of the weights between calls and makes it again when
    a weight changed: in place (an optimizer step, load_state_dict), or through `.data` after
    forget_weights()."""
    model = _model(vocab, "tiny", seed=8)
    requests = [r for r in _requests(copies=1, seed=9) if r.task in ("t2m", "m2t", "prediction")]
    cfg = DecodingConfig(mode="greedy", max_new_tokens=10, max_motion_codes=9)
    lean = MotionGenerator(model, vocab, decoder="lean")
    reference = MotionGenerator(model, vocab, decoder="generate")

    def answers(generator):
        return [r.token_ids for r in generator.generate(requests, cfg)]

    before = answers(lean)
    laid_out = lean._lean._weights
    assert answers(lean) == before and lean._lean._weights is laid_out  # nothing changed: reused

    with torch.no_grad():
        model.lm_head.weight.mul_(-1.0)  # every logit negated
    after = answers(lean)
    assert after != before and after == answers(reference)

    model.load_state_dict(_model(vocab, "tiny", seed=10).state_dict())
    assert answers(lean) == answers(reference) != after

    changed = answers(reference)
    model.lm_head.weight.data.mul_(-1.0)  # invisible to the version counter ...
    lean._lean.forget_weights()  # ... hence forgotten by hand
    assert answers(lean) == answers(reference) != changed
