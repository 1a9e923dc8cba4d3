"""The caption tagger shipped with mgpt: present, loadable, close to HumanML3D's own tokens."""

from __future__ import annotations

from mgpt.evaluator.default_tagger import DEFAULT_TAGGER_PATH, agreement, default_tagger, fit_default, main


def test_shipped_tagger_loads_and_tags_in_the_dataset_convention():
    assert DEFAULT_TAGGER_PATH.is_file()
    tokens = default_tagger().tag("Someone walks forward and then waves the right hand.")
    assert tokens == [
        "someone/PRON",
        "walk/VERB",
        "forward/ADV",
        "and/CCONJ",
        "then/ADV",
        "wave/VERB",
        "the/DET",
        "right/ADJ",
        "hand/NOUN",
    ]


def test_agreement_with_real_humanml3d_tokens(shared_data):
    result = agreement(default_tagger(), shared_data / "humanml3d_mini" / "texts")
    assert result.captions >= 5 and result.tokens >= 50
    assert result.same_token / result.tokens >= 0.7 and result.same_pos >= result.same_token  # measured 0.75 / 0.79


def test_fit_command_writes_a_loadable_tagger(tmp_path):
    out = tmp_path / "tagger.json"
    assert main(["fit", "--out", str(out), "--motions", "60"]) == 0
    assert main(["check", str(tmp_path), "--tagger", str(out)]) == 0  # no texts: zero captions, no error
    assert fit_default(60).tag("a person jumps")[-1] == "jump/VERB"
