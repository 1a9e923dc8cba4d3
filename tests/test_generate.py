import numpy as np
import pytest
import torch
from lm_testing import tiny_model, tiny_vocab

from mgpt.lm.config import DecodingConfig, TaskDecoding
from mgpt.lm.constraints import ConstraintError, TaskConstraintProcessor
from mgpt.lm.generate import GenerationError, GenerationRequest, MotionGenerator
from mgpt.lm.templates import TemplateError, answer_kind, task_names, template_ids

DECODINGS = [
    DecodingConfig(mode="greedy"),
    DecodingConfig(mode="sample", temperature=1.0, top_k=0, top_p=1.0),
    DecodingConfig(mode="sample", temperature=3.0, top_p=0.9),
    DecodingConfig(mode="sample", temperature=0.3, top_k=5),
    DecodingConfig(mode="beam", num_beams=3),
]


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


def _wild_model(vocab, seed):
    """Random weights, embeddings scaled up so the logits are large and spiky."""
    model = tiny_model(vocab, seed)
    with torch.no_grad():
        model.shared.weight.mul_(20.0)
    return model


def _requests(copies):
    rng = np.random.default_rng(0)
    out = []
    for task in task_names():
        for i in range(copies):
            codes = rng.integers(0, 24, int(rng.integers(3, 12))).tolist()
            frames = int(rng.integers(8, 33))
            out.append(GenerationRequest(task, caption="a man walks", codes=codes, num_frames=frames, template_id=i))
    return out


def _check_grammar(vocab, result, request, bounds):
    # Beam search pads finished rows with eos, the other modes with pad: read up to the first eos.
    ids = result.token_ids[1:]
    ids = ids[: ids.index(vocab.eos_id) + 1] if vocab.eos_id in ids else ids
    assert result.issues == [], (request, result)
    if answer_kind(request.task) == "motion":
        assert ids[0] == vocab.motion_start_id and ids[-2:] == [vocab.motion_end_id, vocab.eos_id]
        assert vocab.ids_to_codes(ids[1:-2]) == result.codes.tolist()
        assert bounds[0] <= len(result.codes) <= bounds[1]
        assert result.text == ""
    else:
        banned = set(range(vocab.motion_offset, vocab.motion_ids_end))
        banned |= set(vocab.motion_special_ids) | set(vocab.sentinel_ids)
        assert not banned & set(ids) and len(result.codes) == 0 and len(ids) >= 1


def test_every_output_parses_whatever_the_logits(vocab):
    requests = _requests(copies=16)
    draws = 0
    for seed, decoding in enumerate(DECODINGS):
        generator = MotionGenerator(_wild_model(vocab, seed), vocab)
        decoding.max_new_tokens, decoding.max_motion_codes, decoding.seed = 10, 8, seed
        chosen = requests if decoding.mode != "beam" else requests[::4]
        results = generator.generate(chosen, decoding, batch_size=64)
        for request, result in zip(chosen, results):
            _check_grammar(vocab, result, request, generator.code_bounds(request, decoding))
        draws += len(results)
    assert draws > 800


def test_requested_lengths_are_honoured(vocab):
    generator = MotionGenerator(_wild_model(vocab, 9), vocab)
    cfg = DecodingConfig(mode="sample", seed=0)
    frames = [40, 41, 44, 80]
    requests = [GenerationRequest("t2m_frames", caption="a man walks", num_frames=f) for f in frames]
    requests += [
        GenerationRequest("inbetween", codes=list(range(12))),
        GenerationRequest("prediction", codes=list(range(10)), num_frames=40),
    ]
    got = [len(r.codes) for r in generator.generate(requests, cfg)]
    assert got[0] == 10 and got[1] in (10, 11) and got[2] == 11 and got[3] == 20
    assert got[4] == 6 and got[5] == 8  # middle 50% of 12; 40 frames = 10 codes, 2 given
    cfg.length_slack_codes = 2
    assert generator.code_bounds(requests[0], cfg) == (8, 12)


def test_processor_is_a_grammar_under_random_scores(vocab):
    """Step many rows with random scores, choosing any allowed token: every row stays valid."""
    gen = torch.Generator().manual_seed(0)
    rows, size = 3000, len(vocab) + 7
    is_motion = torch.rand(rows, generator=gen) < 0.6
    min_codes = torch.randint(0, 5, (rows,), generator=gen)
    max_codes = min_codes + torch.randint(1, 6, (rows,), generator=gen)
    proc = TaskConstraintProcessor(vocab, size, is_motion, min_codes, max_codes)
    ids = torch.zeros(rows, 1, dtype=torch.long)
    for _ in range(14):
        scores = proc(ids, torch.randn(rows, size, generator=gen) * 50)
        assert torch.isfinite(scores).any(dim=1).all()
        ids = torch.cat([ids, scores.argmax(dim=1, keepdim=True)], dim=1)
    for row in range(rows):
        parsed = vocab.parse(ids[row])
        seq = ids[row, 1:].tolist()
        assert max(seq) < len(vocab)
        if is_motion[row]:
            assert parsed.well_formed and vocab.eos_id in seq
            assert min_codes[row] <= len(parsed.codes) <= max_codes[row]
        else:
            assert not parsed.has_motion and seq[0] != vocab.eos_id


def test_decoder_injection_and_errors(vocab):
    seen = []

    def decode(codes):
        seen.append([c.clone() for c in codes])
        return [np.full((4 * len(c), 263), float(c[0]), dtype=np.float32) for c in codes]

    generator = MotionGenerator(tiny_model(vocab), vocab, decode_codes=decode)
    requests = [
        GenerationRequest("t2m_frames", caption="a man walks", num_frames=20),
        GenerationRequest("random_caption"),
    ]
    results = generator.generate(requests, DecodingConfig(max_new_tokens=6))
    assert len(seen) == 1 and len(seen[0]) == 1 and seen[0][0].dtype == torch.long
    assert results[0].features.shape == (20, 263) and results[0].features[0, 0] == results[0].codes[0]
    assert results[1].features is None and results[1].text
    with pytest.raises(GenerationError, match="decoding mode"):
        generator.generate(requests, DecodingConfig(mode="nucleus"))
    with pytest.raises(GenerationError, match="decode_codes together with skeleton"):
        MotionGenerator(tiny_model(vocab), vocab, skeleton="humanml3d")
    with pytest.raises(ConstraintError, match="min_codes"):
        TaskConstraintProcessor(vocab, len(vocab), torch.tensor([True]), torch.tensor([5]), torch.tensor([2]))


def test_joints_come_from_the_motion_api(vocab):
    rng = np.random.default_rng(0)

    def decode(codes):
        return [rng.normal(size=(4 * len(c), 263)).astype(np.float32) for c in codes]

    generator = MotionGenerator(tiny_model(vocab), vocab, decode_codes=decode, skeleton="humanml3d")
    result = generator.generate([GenerationRequest("t2m_frames", caption="a man walks", num_frames=16)])[0]
    assert result.joints.shape == (16, 22, 3)


def test_each_task_decodes_as_the_paper_by_default_and_as_configured():
    cfg = DecodingConfig()
    for task in task_names():
        settings = cfg.for_task(task, answer_kind(task))
        if answer_kind(task) == "motion":  # text-to-motion family, prediction, in-between: sampled
            assert (settings.mode, settings.top_k, settings.temperature) == ("sample", 50, 1.0), task
        else:  # captions and lengths: greedy
            assert settings.mode == "greedy", task
    per_task = DecodingConfig(tasks={"m2t": TaskDecoding(mode="beam", num_beams=3)})
    assert per_task.for_task("m2t", "text") == TaskDecoding(mode="beam", num_beams=3)
    assert per_task.for_task("m2length", "text").mode == "greedy"
    # A call's own values win over every task's.
    call = DecodingConfig(mode="greedy", top_k=7)
    assert call.for_task("t2m", "motion") == TaskDecoding(mode="greedy", top_k=7)


def test_a_mixed_batch_samples_motion_answers_and_decodes_text_greedily(vocab):
    generator = MotionGenerator(tiny_model(vocab, 4), vocab)  # mild logits: samples vary
    requests = [
        GenerationRequest("t2m", caption="a man walks"),
        GenerationRequest("m2t", codes=[3, 4, 5, 6]),
        GenerationRequest("t2m", caption="a man walks"),
        GenerationRequest("m2t", codes=[3, 4, 5, 6]),
    ]
    runs = [generator.generate(requests, DecodingConfig(max_new_tokens=8, seed=seed)) for seed in range(4)]
    for results in runs:
        assert [r.task for r in results] == ["t2m", "m2t", "t2m", "m2t"]  # request order kept
    captions = {tuple(results[i].token_ids) for results in runs for i in (1, 3)}
    motions = {tuple(results[i].codes.tolist()) for results in runs for i in (0, 2)}
    assert len(captions) == 1  # greedy: the same caption whatever the seed
    assert len(motions) > 1  # sampled: the motions differ


@pytest.mark.parametrize("task", ["t2m_frames", "frames2m", "t2m_seconds", "seconds2m"])
def test_range_phrasings_bound_the_answer(vocab, task):
    """An "at most N" answer never has more than N frames (codes x 4), "at least N" never fewer,
    "between" both; sampled from a random model with spiky logits, whatever it prefers."""
    generator = MotionGenerator(_wild_model(vocab, 11), vocab)
    cfg = DecodingConfig(max_motion_codes=20, seed=0)
    rng = np.random.default_rng(1)
    requests = []
    for kind in ("at_most", "at_least", "between"):
        for template_id in template_ids(task, kind)[:4]:
            for _ in range(6):
                low, high = sorted(int(x) for x in rng.integers(5, 80, 2))
                bounds = {
                    "at_most": {"max_frames": high},
                    "at_least": {"min_frames": low},
                    "between": {"min_frames": low, "max_frames": max(high, low + 4)},
                }[kind]
                requests.append(GenerationRequest(task, caption="a man walks", template_id=template_id, **bounds))
    results = generator.generate(requests, cfg)
    for request, result in zip(requests, results):
        frames = 4 * len(result.codes)
        assert result.issues == [] and frames >= 4
        if request.max_frames:
            assert frames <= request.max_frames, (request, frames)
        if request.min_frames:
            assert frames >= request.min_frames, (request, frames)
    with pytest.raises(GenerationError, match="no whole number of motion codes"):
        generator.code_bounds(GenerationRequest(task, min_frames=41, max_frames=43), cfg)
    with pytest.raises(TemplateError, match="upper bound"):
        generator.generate([GenerationRequest(task, caption="x", template_id=template_ids(task, "at_most")[0])], cfg)
