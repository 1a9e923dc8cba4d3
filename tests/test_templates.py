import numpy as np
import pytest
from lm_testing import CAPTIONS, tiny_vocab

from mgpt.lm.config import LMConfig
from mgpt.lm.examples import random_instruction_example
from mgpt.lm.templates import (
    TemplateError,
    TemplateSample,
    answer_kind,
    fill,
    fill_input,
    format_seconds,
    load_templates,
    task_names,
)
from mgpt.lm.vocab import MASKED_CODE

PROTOCOL = {
    "t2m", "t2m_frames", "t2m_seconds", "length2m", "random_m", "m2t", "m2t_length", "m2length",
    "caption2length", "length2caption", "random_caption", "prediction", "inbetween",
}


@pytest.fixture(scope="module")
def vocab():
    return tiny_vocab()


def _normal(text):
    return " ".join(text.lower().split())


def test_every_protocol_task_has_many_train_and_disjoint_heldout_phrasings():
    train, heldout = load_templates("train"), load_templates("heldout")
    assert set(task_names()) == PROTOCOL == set(train) == set(heldout)
    for task in PROTOCOL:
        train_inputs = {_normal(t.input) for t in train[task]}
        held_inputs = {_normal(t.input) for t in heldout[task]}
        assert len(train_inputs) == len(train[task]) >= 30, task
        assert len(held_inputs) == len(heldout[task]) >= 5, task
        assert not train_inputs & held_inputs, task
    with pytest.raises(TemplateError, match="split"):
        load_templates("test")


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
