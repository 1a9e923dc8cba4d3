"""The caption tagger for untagged captions is fitted from tagged caption files and reloads."""

from __future__ import annotations

from data_pipelines.fit_caption_tagger import main
from mgpt.data.procedural import ProceduralConfig, build_folder
from mgpt.eval.pos_tagger import CaptionTagger


def test_fitted_tagger_tags_an_untagged_caption(tmp_path, capsys):
    build_folder(ProceduralConfig(num_motions=200), tmp_path / "raw")
    out = tmp_path / "tagger.json"
    assert main(["--texts", str(tmp_path / "raw" / "texts"), "--out", str(out)]) == 0
    tags = CaptionTagger.load(out).tag("a person walks forward slowly")
    assert tags[:3] == ["a/DET", "person/NOUN", "walk/VERB"]
    first = out.read_bytes()
    assert main(["--texts", str(tmp_path / "raw" / "texts"), "--out", str(out)]) == 0
    assert out.read_bytes() == first  # same files and seed, same tagger
    assert main(["--texts", str(tmp_path / "none"), "--out", str(out)]) == 2
    assert "no tagged captions" in capsys.readouterr().err
