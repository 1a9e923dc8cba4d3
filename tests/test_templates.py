import re
from collections import defaultdict

import numpy as np
import pytest
from lm_testing import CAPTIONS, tiny_vocab
from template_similarity import canonical, near_duplicates

from mgpt.lm.config import CompletionConfig, LMConfig
from mgpt.lm.examples import random_instruction_example
from mgpt.lm.templates import (
    LENGTH_KINDS,
    TemplateError,
    TemplateSample,
    answer_kind,
    fill,
    fill_input,
    format_seconds,
    load_templates,
    split_for_task,
    task_names,
    template_ids,
)
from mgpt.lm.vocab import MASKED_CODE

# The paper's 15 core tasks: the 18 sub-tasks of the official instruction set, with the three whose
# frames / seconds variants differ only in the unit of the answer (motion-to-length,
# caption-to-length, length-to-caption) merged, as the paper's task table shows them.
PROTOCOL = {
    "t2m",
    "t2m_frames",
    "t2m_seconds",
    "frames2m",
    "seconds2m",
    "random_m",
    "m2t",
    "m2t_frames",
    "m2t_seconds",
    "m2length",
    "caption2length",
    "length2caption",
    "random_caption",
    "prediction",
    "inbetween",
}
# Tasks whose prompt states the motion's length, by unit: the frames and seconds versions of one
# task share a near-duplicate check (a phrasing with the unit swapped is not a new phrasing).
UNIT_SIBLINGS = [{"t2m_frames", "t2m_seconds"}, {"frames2m", "seconds2m"}, {"m2t_frames", "m2t_seconds"}]
# Length tasks whose motion answer the decoder bounds (exact and range phrasings).
LENGTH_TASKS = {"t2m_frames", "t2m_seconds", "frames2m", "seconds2m"}


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


def _normal(text):
    return " ".join(text.lower().split())


def _all_templates():
    return [t for split in ("train", "heldout") for ts in load_templates(split).values() for t in ts]


def test_over_a_thousand_training_and_a_hundred_heldout_phrasings_over_the_15_tasks():
    train, heldout = load_templates("train"), load_templates("heldout")
    assert set(task_names()) == PROTOCOL == set(train) == set(heldout)
    assert sum(len(ts) for ts in train.values()) >= 1000
    assert sum(len(ts) for ts in heldout.values()) >= 100
    for task in PROTOCOL:
        assert len(train[task]) >= 30 and len(heldout[task]) >= 2, task
        train_inputs = {_normal(t.input) for t in train[task]}
        assert not train_inputs & {_normal(t.input) for t in heldout[task]}, task
    with pytest.raises(TemplateError, match="split"):
        load_templates("test")


def test_no_two_phrasings_of_a_task_are_near_duplicates():
    by_group = defaultdict(list)
    for t in _all_templates():  # train and held-out together: a held-out phrasing must be new
        group = next((i for i, g in enumerate(UNIT_SIBLINGS) if t.task in g), t.task)
        by_group[group].append(t)
    found = []
    for templates in by_group.values():
        pairs = near_duplicates([t.input for t in templates])
        found += [(templates[a].input, templates[b].input) for a, b in pairs]
    assert not found, found[:10]
    # Across tasks not even the canonical forms may coincide (the task would be ambiguous).
    owners = defaultdict(set)
    for t in _all_templates():
        owners[canonical(t.input)].add(t.task)
    assert not [form for form, tasks in owners.items() if len(tasks) > 1]


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ("Make a motion of: {caption}", "create a Movement of {caption}!"),  # punctuation, case, synonyms
        ("Describe this motion: {motion}", "Please describe the motion {motion}"),  # filler word, article
        ("Make a motion of: {caption}", "Make a motion from: {caption}"),  # one word substituted
        ("Make a motion of: {caption}", "Make a short motion of: {caption}"),  # one word inserted
        ("A clip of {frames} frames: {caption}", "A clip of {seconds} seconds: {caption}"),  # only the unit
        ("Lasting no more than {max_frames} frames: {caption}", "Lasting up to {max_seconds} seconds: {caption}"),
    ],
)
def test_the_near_duplicate_rule_catches_punctuation_synonyms_and_one_word(a, b):
    assert near_duplicates([a, b]) == [(0, 1)]


@pytest.mark.parametrize(
    ("a", "b"),
    [
        ("Make a motion of: {caption}", "Show the body doing this, pose after pose: {caption}"),
        ("Lasting at most {max_frames} frames: {caption}", "Lasting at least {min_frames} frames: {caption}"),
        ("Describe this motion: {motion}", "Which everyday action is the skeleton doing? {motion}"),
    ],
)
def test_the_near_duplicate_rule_keeps_different_phrasings_apart(a, b):
    assert near_duplicates([a, b]) == []


def test_every_length_task_states_exact_and_range_lengths():
    for split in ("train", "heldout"):
        for task in LENGTH_TASKS | {"length2caption"}:
            kinds = {t.length_kind for t in load_templates(split)[task]}
            assert kinds == set(LENGTH_KINDS), (task, split, kinds)
            for kind in LENGTH_KINDS:
                assert template_ids(task, kind, split), (task, kind, split)
        # Exact phrasings come first: template 0 of a length task is an exact one.
        for task in LENGTH_TASKS:
            assert load_templates(split)[task][0].length_kind == "exact"


def test_every_template_fills_and_round_trips_through_the_tokenizer(vocab):
    rng = np.random.default_rng(0)
    for split in ("train", "heldout"):
        for task, templates in load_templates(split).items():
            for t in templates:
                codes = rng.integers(0, vocab.codebook_size, int(rng.integers(10, 50))).tolist()
                caption = CAPTIONS[t.template_id % len(CAPTIONS)]
                sample = TemplateSample(caption, codes, int(rng.integers(40, 197)), 20.0)
                inp, out = fill(task, t.template_id, sample, vocab, split)
                assert "{" not in inp + out and inp.strip(), (task, t)
                parsed_in, parsed_out = vocab.parse(vocab.encode(inp)), vocab.parse(vocab.encode(out))
                assert parsed_in.well_formed and parsed_out.well_formed
                n = len(codes)
                if task == "prediction":
                    given = round(0.2 * n)
                    assert parsed_in.codes == codes[:given] and parsed_out.codes == codes[given:]
                elif task == "inbetween":
                    kept = round(0.25 * n)
                    assert parsed_in.codes == codes[:kept] + [MASKED_CODE] * (n - 2 * kept) + codes[n - kept :]
                    assert parsed_out.codes == codes[kept : n - kept]
                else:
                    if "{motion}" in t.input:
                        assert parsed_in.codes == codes
                    if answer_kind(task) == "motion":
                        assert parsed_out.codes == codes and out == vocab.motion_to_string(codes)
                    else:
                        assert not parsed_out.has_motion and not parsed_out.codes
                if "{caption}" in t.output:
                    assert out == sample.caption
                lengths = {"frames": str(sample.num_frames), "seconds": format_seconds(sample.num_frames, 20.0)}
                for field, value in lengths.items():
                    if "{" + field + "}" in t.input:
                        assert value in inp
                    if "{" + field + "}" in t.output:
                        assert value in out and value in parsed_out.text


def test_lengths_are_true_frames_and_seconds(vocab):
    assert (format_seconds(123, 20.0), format_seconds(120, 20.0), format_seconds(50, 12.5)) == ("6.2", "6", "4")
    templates = load_templates("train")["m2length"]
    frames_t = next(t for t in templates if t.output == "{frames} frames")
    seconds_t = next(t for t in templates if t.output == "{seconds} seconds")
    sample = {"caption": "x", "codes": list(range(10)), "num_frames": 157, "fps": 20.0}
    assert fill("m2length", frames_t.template_id, sample, vocab)[1] == "157 frames"
    assert fill("m2length", seconds_t.template_id, sample, vocab)[1] == "7.8 seconds"


@pytest.mark.parametrize("fps", [20.0, 12.5])
def test_drawn_range_bounds_always_hold_the_motion(vocab, fps):
    rng = np.random.default_rng(3)
    for task in ("t2m_frames", "t2m_seconds", "frames2m", "seconds2m"):
        for kind in ("at_most", "at_least", "between"):
            for template_id in template_ids(task, kind):
                frames = int(rng.integers(24, 197))
                codes = [i % vocab.codebook_size for i in range(frames // 4)]
                sample = TemplateSample("a man walks", codes, frames, fps)
                prompt, _ = fill(task, template_id, sample, vocab, rng=rng)
                stated = [float(x) for x in re.findall(r"\d+(?:\.\d+)?", prompt)]  # the caption has no digits
                low, high = stated if kind == "between" else (stated[0], stated[0])
                scale = fps if task.startswith(("t2m_seconds", "seconds")) else 1.0
                if kind in ("at_least", "between"):
                    # At or below what the codes cover: the decoder's answer of that many codes holds.
                    assert low * scale <= len(codes) * 4 + 1e-6, (prompt, frames)
                if kind in ("at_most", "between"):
                    assert high * scale >= frames - 1e-6, (prompt, frames)


def test_inbetween_training_masks_a_random_span_of_about_half():
    rng = np.random.default_rng(0)
    cfg = CompletionConfig()
    fractions, starts = [], set()
    for _ in range(2000):
        n = int(rng.integers(10, 50))
        shown, target = split_for_task("inbetween", list(range(n)), cfg, rng)
        masked = [i for i, c in enumerate(shown) if c == MASKED_CODE]
        assert masked == list(range(masked[0], masked[-1] + 1))  # one span
        assert masked[0] > 0 and masked[-1] < n - 1  # something kept at each end
        assert target == list(range(masked[0], masked[-1] + 1))
        fractions.append(len(masked) / n)
        starts.add(masked[0] / n)
    assert abs(np.mean(fractions) - 0.5) < 0.02
    assert min(fractions) >= 0.4 - 0.05 and max(fractions) <= 0.6 + 0.05
    assert min(starts) < 0.1 and max(starts) > 0.4  # the span moves


@pytest.mark.parametrize("n", range(3, 60))
def test_inbetween_evaluation_never_masks_the_kept_ends(n):
    shown, target = split_for_task("inbetween", list(range(n)))  # no rng: the evaluation's cut
    masked = [i for i, c in enumerate(shown) if c == MASKED_CODE]
    kept = round(0.25 * n)
    if n - 2 * kept >= 1:  # the first and last 25 % stay, the middle is asked for
        assert masked == list(range(kept, n - kept))
    assert masked and masked[0] > 0 and masked[-1] < n - 1 and target == masked


def test_prediction_shows_the_configured_fraction():
    codes = list(range(40))
    assert split_for_task("prediction", codes) == (codes[:8], codes[8:])
    assert split_for_task("prediction", codes, CompletionConfig(prediction_given=0.5)) == (codes[:20], codes[20:])


def test_missing_fields_and_unknown_names_raise(vocab):
    with pytest.raises(TemplateError, match="needs a caption"):
        fill("t2m", 0, TemplateSample(caption="", codes=[1, 2]), vocab)
    with pytest.raises(TemplateError, match="num_frames"):
        fill("t2m_frames", 0, TemplateSample(caption="walk", codes=[1, 2], num_frames=0), vocab)
    with pytest.raises(TemplateError, match="needs motion codes"):
        fill("m2t", 0, TemplateSample(caption="walk"), vocab)
    with pytest.raises(TemplateError, match="unknown task"):
        fill("dance", 0, TemplateSample(caption="walk"), vocab)
    with pytest.raises(TemplateError, match="no template_id"):
        fill("t2m", 999, TemplateSample(caption="walk"), vocab)
    with pytest.raises(TemplateError, match="at least 3 codes"):
        fill("inbetween", 0, TemplateSample(codes=[1, 2]), vocab)
    # A prompt alone does not need the target's caption.
    assert vocab.motion_to_string([1, 2, 3]) in fill_input("m2t", 0, TemplateSample(codes=[1, 2, 3]), vocab)


def test_random_instruction_examples_cover_the_tasks_the_sample_can_serve(vocab):
    rng = np.random.default_rng(5)
    cfg = LMConfig()
    full = TemplateSample("a person waves", list(range(12)), 48)
    seen = {random_instruction_example(full, vocab, cfg, rng).task for _ in range(300)}
    assert seen == PROTOCOL
    no_caption = TemplateSample("", [1, 2], 8)  # too short for in-between, no caption
    tasks = {random_instruction_example(no_caption, vocab, cfg, rng).task for _ in range(200)}
    assert tasks and not tasks & {"t2m", "m2t", "inbetween", "caption2length", "random_caption"}
    example = random_instruction_example(full, vocab, cfg, rng, tasks=["m2t"])
    assert example.labels == vocab.encode("a person waves")
    with pytest.raises(TemplateError, match="fills no template"):
        random_instruction_example(TemplateSample(), vocab, cfg, rng, tasks=["t2m"])
