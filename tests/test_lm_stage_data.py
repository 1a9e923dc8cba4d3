"""LM stage data: the pre-training mixture, instruction sampling, pair shards, the epoch-tagging
sampler and the optimizer schedule (no Trainer runs here; see test_lm_stages.py for those)."""

from __future__ import annotations

import json
import re
from collections import Counter

import numpy as np
import pytest
import torch
from lm_stage_fakes import CODEBOOK, fake_token_sample, tiny_token_set, write_token_shards

from mgpt.data.sampler import EpochTaggedSampler, ResumableDistributedSampler
from mgpt.lm.config import LMConfig
from mgpt.lm.examples import collate_with_tasks
from mgpt.lm.model import build_model
from mgpt.lm.objective import per_task_sums, seq2seq_loss
from mgpt.lm.span_corruption import reconstruct
from mgpt.lm.stage_config import PRETRAIN_OBJECTIVES
from mgpt.lm.stage_vocab import build_stage_vocab, vocab_fingerprint
from mgpt.lm.templates import task_names
from mgpt.lm.vocab import VocabError
from mgpt.stages.instruct_data import InstructFromPairs, InstructFromTokens
from mgpt.stages.optim import build_optimizer_and_schedule, lr_factor
from mgpt.stages.pair_shards import MotionStringer, build_pairs, write_pair_shards
from mgpt.stages.pretrain_data import MixtureError, PretrainMixture
from mgpt.stages.token_data import TokenDataError, load_pair_split, load_token_split

LM = LMConfig(preset="tiny", text_vocab_size=300, dropout_rate=0.0)
ALL = {name: 1.0 for name in PRETRAIN_OBJECTIVES}


@pytest.fixture(scope="module")
def tokens(tmp_path_factory):
    return tiny_token_set(tmp_path_factory.mktemp("tok"), train=10, val=3, uncaptioned=2)


@pytest.fixture(scope="module")
def items(tokens):
    return load_token_split(tokens, "train")


@pytest.fixture(scope="module")
def vocab(items):
    return build_stage_vocab(LM, CODEBOOK, [c.text for it in items for c in it.captions])


def test_vocab_is_rebuilt_identically(items, vocab):
    again = build_stage_vocab(LM, CODEBOOK, [c.text for it in items for c in it.captions])
    assert vocab_fingerprint(again) == vocab_fingerprint(vocab)


def test_a_saved_vocabulary_can_be_pinned(tmp_path, vocab):
    vocab.save_pretrained(tmp_path)
    assert vocab_fingerprint(build_stage_vocab(LM, CODEBOOK, [], str(tmp_path))) == vocab_fingerprint(vocab)
    with pytest.raises(VocabError, match="the token shards use 64"):
        build_stage_vocab(LM, 64, [], str(tmp_path))


def test_every_objective_reaches_the_loss_with_a_finite_gradient(items, vocab):
    mixture = PretrainMixture(items, vocab, LM, ALL)
    by_objective = {}
    for epoch in range(10):
        for i in range(len(mixture)):
            ex = mixture[(i, epoch)]
            by_objective.setdefault(ex.task, ex)
    assert set(by_objective) == set(PRETRAIN_OBJECTIVES)
    torch.manual_seed(0)
    model = build_model(LM, vocab)
    names = list(PRETRAIN_OBJECTIVES)
    batch = collate_with_tasks([by_objective[n] for n in names], vocab.pad_id)
    for name in names:
        model.zero_grad()
        sums, counts = per_task_sums(seq2seq_loss(model, batch), batch["task"], names)
        assert counts[names.index(name)] > 0
        # Only this objective's rows: the gradient must come from its tokens alone.
        row = names.index(name)
        single = {k: v[row : row + 1] for k, v in batch.items()}
        loss = seq2seq_loss(model, single).loss
        assert torch.isfinite(loss)
        loss.backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)
        assert sum(float(g.abs().sum()) for g in grads) > 0
        assert torch.isclose(sums[row] / counts[row], loss.detach(), rtol=1e-4)


def test_span_examples_are_sentinel_corruptions_of_the_motion_string(items, vocab):
    mixture = PretrainMixture(items, vocab, LM, {"span_motion": 1.0})
    for i in range(len(mixture)):
        ex = mixture[(i, 3)]
        assert ex.task == "span_motion"
        item = items[int(mixture.pool[i])]
        original = vocab.encode(vocab.motion_to_string(item.codes), add_eos=False)
        rebuilt = reconstruct(ex.input_ids[:-1], ex.labels[:-1], vocab.sentinel_ids)
        assert rebuilt == original
        dropped = len(original) - (len(ex.input_ids) - 1 - sum(t in vocab.sentinel_ids for t in ex.input_ids))
        assert dropped == max(1, round(0.15 * len(original)))


def test_mixture_weights_decide_the_objectives(items, vocab):
    mixture = PretrainMixture(items, vocab, LM, {"span_text": 1.0, "t2m": 3.0, "m2t": 0.0})
    seen = Counter(mixture[(i, e)].task for e in range(40) for i in range(len(mixture)))
    assert set(seen) == {"span_text", "t2m"}
    assert 2.0 < seen["t2m"] / seen["span_text"] < 4.5
    # Uncaptioned motions serve no text objective: they are left out of this pool.
    assert mixture.unusable == 2 and len(mixture) == len(items) - 2
    with pytest.raises(MixtureError, match="unknown objective"):
        PretrainMixture(items, vocab, LM, {"span_video": 1.0})
    with pytest.raises(MixtureError, match="weight 0"):
        PretrainMixture(items, vocab, LM, {"t2m": 0.0})


def test_examples_depend_on_index_and_epoch_only(items, vocab):
    a, b = PretrainMixture(items, vocab, LM, ALL, seed=5), PretrainMixture(items, vocab, LM, ALL, seed=5)
    assert all(a[(i, 2)].input_ids == b[(i, 2)].input_ids for i in range(len(a)))
    changed = sum(a[(i, 0)].input_ids != a[(i, 1)].input_ids for i in range(len(a)))
    assert changed >= len(a) // 2


def test_epoch_tagged_sampler_follows_the_global_stream():
    inner = ResumableDistributedSampler(5, rank=1, world_size=2, seed=0)
    tagged = EpochTaggedSampler(inner)
    it = iter(tagged)
    got = [next(it) for _ in range(6)]
    # Rank 1 reads global positions 1, 3, 5, 7, 9, 11: epochs 0, 0, 1, 1, 1, 2.
    assert [e for _, e in got] == [0, 0, 1, 1, 1, 2]
    plain = iter(ResumableDistributedSampler(5, rank=1, world_size=2, seed=0))
    assert [i for i, _ in got] == [next(plain) for _ in range(6)]
    tagged.advance(8)  # 8 samples of the stream consumed by both ranks: rank 1 resumes at position 9
    assert next(iter(tagged))[1] == 1
    assert tagged.state_dict()["consumed"] == 8


def test_balanced_sampling_serves_every_task_evenly(items, vocab):
    data = InstructFromTokens(items, vocab, LM, sampling="balanced")
    seen = Counter(data[(i, e)].task for e in range(30) for i in range(len(data)))
    assert set(seen) == set(task_names())
    expected = sum(seen.values()) / len(seen)
    assert all(0.6 * expected < n < 1.4 * expected for n in seen.values()), seen


def test_task_restriction_and_weights(items, vocab):
    only = InstructFromTokens(items, vocab, LM, tasks=["t2m"])
    assert {only[(i, e)].task for e in range(3) for i in range(len(only))} == {"t2m"}
    weighted = InstructFromTokens(items, vocab, LM, task_weights={"m2t": 0.0, "t2m": 4.0})
    seen = Counter(weighted[(i, e)].task for e in range(20) for i in range(len(weighted)))
    assert "m2t" not in seen and seen.most_common(1)[0][0] == "t2m"
    with pytest.raises(TokenDataError, match="unknown task"):
        InstructFromTokens(items, vocab, LM, tasks=["dance_battle"])
    with pytest.raises(TokenDataError, match="only apply to sampling=balanced"):
        InstructFromTokens(items, vocab, LM, sampling="natural", task_weights={"t2m": 2.0})


def test_natural_sampling_leaves_caption_tasks_to_captioned_motions(items, vocab):
    data = InstructFromTokens(items, vocab, LM, sampling="natural")
    uncaptioned = [i for i, row in enumerate(data.pool) if not items[row].captions]
    assert uncaptioned
    tasks = {data[(i, e)].task for i in uncaptioned for e in range(30)}
    assert tasks and tasks <= {"frames2m", "seconds2m", "random_m", "m2length", "prediction", "inbetween"}


def test_lengths_are_true_frames_of_the_captioned_clip(tokens, vocab):
    item = next(it for it in load_token_split(tokens, "train") if len(it.captions) == 3)
    clip = item.views()[2]  # the sub-clip caption: the second half of the motion
    assert clip.num_frames == item.num_frames - int(item.num_frames / 2)
    assert len(clip.codes) == item.num_frames // 4 - int(item.num_frames / 2) // 4
    data = InstructFromTokens([item], vocab, LM, tasks=["caption2length"], sampling="natural")
    examples = [data[(0, e)] for e in range(40)]
    matched = set()
    for ex in examples:
        answer = vocab.decode_text(ex.labels)
        number = re.search(r"\d+(\.\d+)?", answer).group()
        # Whole numbers may be frames or seconds; seconds carry one decimal (within a frame).
        candidates = [(float(number) * 20.0, 1.0)] + ([] if "." in number else [(float(number), 0.0)])
        hits = [f for f in (item.num_frames, clip.num_frames) for v, tol in candidates if abs(v - f) <= tol]
        assert hits, (answer, item.num_frames, clip.num_frames)
        matched.update(hits)
    assert matched == {item.num_frames, clip.num_frames}


def test_motion_stringer_renders_like_the_vocabulary(vocab):
    codes = [0, 5, -1, CODEBOOK - 1]
    assert MotionStringer(CODEBOOK).motion_to_string(codes) == vocab.motion_to_string(codes)


def test_pair_shards_are_deterministic_and_load(tmp_path, items, vocab):
    def write(folder, seed):
        pairs = {"train": build_pairs(items, CODEBOOK, seed, draws_per_motion=3)}
        write_pair_shards(pairs, tmp_path / folder, seed=seed, shards_per_split=2)
        return sorted((tmp_path / folder).rglob("*.tar"))

    first, second, other = write("a", 0), write("b", 0), write("c", 1)
    assert [p.read_bytes() for p in first] == [p.read_bytes() for p in second]
    assert [p.read_bytes() for p in first] != [p.read_bytes() for p in other]
    pairs = load_pair_split(tmp_path / "a", "train")
    assert len(pairs) == 3 * len(items)
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert sum(manifest["splits"]["train"]["tasks"].values()) == len(pairs)
    data = InstructFromPairs(pairs, vocab, LM, tasks=["t2m", "m2t"], sampling="balanced")
    tasks = Counter(data[(i, e)].task for e in range(10) for i in range(len(data)))
    assert set(tasks) == {"t2m", "m2t"}
    ex = data[(0, 0)]
    assert ex.input_ids[-1] == vocab.eos_id and ex.labels[-1] == vocab.eos_id


def test_bad_token_shards_are_refused(tmp_path):
    samples = {"train": [fake_token_sample(0, "train", codebook=64)]}
    write_token_shards(tmp_path / "tok", samples, codebook=64)
    manifest = tmp_path / "tok" / "manifest.json"
    manifest.write_text(manifest.read_text().replace("token_shards", "motion_shards"))
    with pytest.raises(TokenDataError, match="not token shards"):
        load_token_split(tmp_path / "tok", "train")
    with pytest.raises(TokenDataError, match="missing"):
        load_token_split(tmp_path / "nowhere", "train")


def test_warmup_then_cosine_schedule():
    assert lr_factor(0, 4, 104, 0.1) == pytest.approx(0.25)
    assert lr_factor(3, 4, 104, 0.1) == pytest.approx(1.0)
    assert lr_factor(54, 4, 104, 0.1) == pytest.approx(0.55)
    assert lr_factor(104, 4, 104, 0.1) == pytest.approx(0.1)
    assert lr_factor(500, 4, 104, 0.1) == pytest.approx(0.1)
    cfg = type(
        "Optim", (), {"lr": 1e-2, "weight_decay": 0.01, "betas": (0.9, 0.99), "warmup_steps": 2, "min_lr_ratio": 0.0}
    )()
    setup = build_optimizer_and_schedule([torch.nn.Parameter(torch.zeros(2))], cfg, max_steps=10)
    opt, sched = setup["optimizer"], setup["lr_scheduler"]["scheduler"]
    lrs = []
    for _ in range(10):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(5e-3) and lrs[1] == pytest.approx(1e-2)
    assert all(a >= b for a, b in zip(lrs[1:], lrs[2:])) and lrs[-1] < 1e-3
    assert np.isfinite(lrs).all()


def test_prediction_shows_its_share_and_inbetween_masks_a_random_half(items, vocab):
    data = InstructFromTokens(items, vocab, LM, tasks=["prediction", "inbetween"])
    views = {tuple(int(c) for c in v.codes) for it in items for v in it.views()}
    seen = set()
    for i in range(len(data)):
        ex = data[(i, 0)]
        given, rest = vocab.parse(ex.input_ids).codes, vocab.parse(ex.labels).codes
        if ex.task == "prediction":
            n = len(given) + len(rest)
            assert len(given) == max(1, round(0.2 * n))
            assert tuple(given + rest) in views
        else:  # training masks one random span of about half the codes, something kept at each end
            masked = [j for j, c in enumerate(given) if c == -1]
            start, stop, n = masked[0], masked[-1] + 1, len(given)
            assert masked == list(range(start, stop)) and len(rest) == len(masked) and start > 0 and stop < n
            assert 0.4 * n - 1 <= len(rest) <= 0.6 * n + 1
            assert tuple(given[:start] + rest + given[stop:]) in views
        seen.add(ex.task)
    assert seen == {"prediction", "inbetween"}


def test_the_loss_is_transformers_token_mean_or_the_sum_over_a_pools_loss_tokens(items, vocab):
    from mgpt.data.length_pool import LOSS_TOKENS

    mixture = PretrainMixture(items, vocab, LM, ALL)
    batch = collate_with_tasks([mixture[(i, 0)] for i in range(6)], vocab.pad_id)
    torch.manual_seed(0)
    model = build_model(LM, vocab).eval()
    ours = seq2seq_loss(model, batch)
    reference = model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"], labels=batch["labels"]).loss
    assert torch.isclose(ours.loss, reference, rtol=1e-5) and torch.isclose(ours.token_mean, reference, rtol=1e-5)
    pooled = seq2seq_loss(model, {**batch, LOSS_TOKENS: torch.tensor(50.0)})
    assert torch.isclose(pooled.loss, ours.row_sum.sum() / 50.0, rtol=1e-5)
    assert torch.isclose(pooled.token_mean, reference, rtol=1e-5)  # what train/loss logs stays the batch's mean
