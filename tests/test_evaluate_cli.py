"""`mgpt-eval` end to end on tiny inputs: a random tiny bundle, a random tiny evaluator, procedural shards."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bundle_testing import tiny_motiongpt
from eval_fakes import procedural_shards, random_evaluator

from mgpt.eval.app import main
from mgpt.eval.protocol import REAL_ROW
from mgpt.eval.tables import TABLE2_COLUMNS
from mgpt.evaluator.checkpoint import save_evaluator

SMALL = [
    "--replications",
    "2",
    "--group-size",
    "8",
    "--diversity-pairs",
    "8",
    "--mm-captions",
    "2",
    "--mm-generations",
    "3",
    "--mm-pairs",
    "2",
    "--decoding",
    "sample",
    "--no-progress",
    "--batch-size",
    "16",
]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    shards = procedural_shards(root / "shards", 60, splits=(0.6, 0.1, 0.3))
    evaluator = save_evaluator(root / "evaluator", *_parts(random_evaluator(shards)))
    bundle = tiny_motiongpt().save_pretrained(root / "bundle")
    return shards, evaluator, bundle


def _parts(loaded):
    return loaded.model, loaded.vocab, loaded.normalizer, loaded.tagger


def _run(shards, evaluator, bundle, out, *extra) -> int:
    args = ["--shards", str(shards), "--evaluator", str(evaluator), "--out", str(out), *SMALL, *extra]
    if bundle is not None:
        args += ["--bundle", str(bundle)]
    return main(args)


@pytest.fixture(scope="module")
def evaluated(inputs, tmp_path_factory):
    shards, evaluator, bundle = inputs
    out = tmp_path_factory.mktemp("out")
    assert _run(shards, evaluator, bundle, out) == 0
    return out


def test_evaluate_writes_json_and_paper_tables(evaluated):
    report = json.loads((evaluated / "metrics.json").read_text())
    assert set(report["results"]) == {"t2m", "m2t", "prediction", "inbetween", "reconstruction"}
    for task, rows in report["results"].items():
        assert list(rows) == [REAL_ROW, "MotionGPT"], task
    t2m = report["results"]["t2m"]["MotionGPT"]
    assert len(t2m["fid"]["values"]) == 2 and t2m["multimodality"]["mean"] > 0  # sampled generations differ
    assert report["results"]["reconstruction"]["MotionGPT"]["mpjpe"]["mean"] > 0
    tables = (evaluated / "tables.md").read_text()
    header = "| Methods | " + " | ".join(h for _, _, h in TABLE2_COLUMNS) + " |"
    assert header in tables
    assert "Table 8" in tables and "| Real |" in tables and "| MotionGPT |" in tables
    # The paper protocol is the default; every table's caption names it and the decoding.
    assert report["protocol"]["protocol"] == "paper"
    assert report["protocol"]["decoding"]["MotionGPT"]["m2t"] == {
        "mode": "sample",
        "temperature": 1.0,
        "top_k": 50,
        "top_p": 1.0,
        "max_new_tokens": 39,
    }  # --decoding sample
    captions = [line for line in tables.splitlines() if line.startswith("*Protocol: paper (")]
    assert len(captions) == tables.count("| Methods |") == 7
    assert all("MotionGPT decoding:" in c for c in captions[:-1]) and "Tokenizer" in captions[-1]


def test_length_protocol_is_labelled_not_comparable(inputs, tmp_path, capsys):
    shards, evaluator, bundle = inputs
    assert (
        _run(shards, evaluator, bundle, tmp_path, "--tasks", "t2m", "--protocol", "length", "--replications", "1") == 0
    )
    report = json.loads((tmp_path / "metrics.json").read_text())
    assert (report["protocol"]["protocol"], report["protocol"]["length"]) == ("length", "gt")
    tables = (tmp_path / "tables.md").read_text()
    captions = [line for line in tables.splitlines() if line.startswith("*Protocol: length (")]
    assert len(captions) == tables.count("| Methods |") == 2
    assert all("not comparable with the paper" in c for c in captions)
    assert "not comparable with the paper" in capsys.readouterr().out  # the printed table's caption too


def test_greedy_answers_still_get_sampled_multimodality(inputs, tmp_path):
    shards, evaluator, bundle = inputs
    args = [a for a in SMALL if a not in ("--decoding", "sample")] + ["--decoding", "greedy", "--tasks", "t2m"]
    args[args.index("--replications") + 1] = "1"
    assert (
        main(
            [
                "--shards",
                str(shards),
                "--evaluator",
                str(evaluator),
                "--bundle",
                str(bundle),
                "--out",
                str(tmp_path),
                *args,
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / "metrics.json").read_text())
    sampled = {"mode": "sample", "temperature": 1.0, "top_k": 50, "top_p": 1.0}  # the paper's MultiModality sampling
    assert report["protocol"]["decoding"]["MotionGPT"] == {"t2m": {"mode": "greedy"}, "multimodality": sampled}
    assert report["results"]["t2m"]["MotionGPT"]["multimodality"]["mean"] > 0
    assert (
        "MotionGPT decoding: text-to-motion greedy; MultiModality sampling (temperature 1, top-k 50, top-p 1)"
        in (tmp_path / "tables.md").read_text()
    )


def test_same_seed_gives_the_same_files(inputs, evaluated, tmp_path):
    shards, evaluator, bundle = inputs
    assert _run(shards, evaluator, bundle, tmp_path) == 0
    assert (tmp_path / "metrics.json").read_bytes() == (evaluated / "metrics.json").read_bytes()
    assert (tmp_path / "tables.md").read_bytes() == (evaluated / "tables.md").read_bytes()


def test_without_a_model_only_the_real_rows(inputs, tmp_path, capsys):
    shards, evaluator, _ = inputs
    assert (
        _run(shards, evaluator, None, tmp_path, "--tasks", "t2m,m2t", "--protocol", "length", "--length", "predicted")
        == 0
    )
    report = json.loads((tmp_path / "metrics.json").read_text())
    assert report["protocol"]["length"] == "predicted" and report["protocol"]["protocol"] == "length"
    assert all(list(rows) == [REAL_ROW] for rows in report["results"].values())
    assert "T2M R TOP1" in capsys.readouterr().out


@pytest.mark.parametrize(
    "case, message",
    [
        ("missing_shards", "does not exist"),
        ("missing_evaluator", "does not exist"),
        ("not_an_evaluator", "holds no evaluator"),
        ("bad_task", "unknown or no tasks"),
        ("reconstruction_without_tokenizer", "needs a tokenizer"),
        ("too_few_motions", "captioned motions"),
        ("bad_bundle", "bundle"),
        ("missing_tagger", "does not exist"),
        ("official_without_glove", "--glove"),
        ("paper_with_predicted_length", "--protocol length"),
    ],
)
def test_bad_inputs_exit_2_with_one_line(inputs, tmp_path, capsys, case, message):
    shards, evaluator, _bundle = inputs
    empty = tmp_path / "empty"
    empty.mkdir()
    args = {
        "missing_shards": (tmp_path / "nope", evaluator, None, []),
        "missing_evaluator": (shards, tmp_path / "nope", None, []),
        "not_an_evaluator": (shards, empty, None, []),
        "bad_task": (shards, evaluator, None, ["--tasks", "t2m,dance"]),
        "reconstruction_without_tokenizer": (shards, evaluator, None, ["--tasks", "reconstruction"]),
        "too_few_motions": (shards, evaluator, None, ["--tasks", "t2m", "--diversity-pairs", "5000"]),
        "bad_bundle": (shards, evaluator, empty, ["--tasks", "t2m"]),
        "missing_tagger": (shards, evaluator, None, ["--tasks", "m2t", "--tagger", str(tmp_path / "nope.json")]),
        "official_without_glove": (shards, evaluator, None, ["--official-evaluator", str(evaluator / "Mean.npy")]),
        "paper_with_predicted_length": (shards, evaluator, None, ["--tasks", "t2m", "--length", "predicted"]),
    }[case]
    code = _run(args[0], args[1], args[2], tmp_path / "out", *args[3])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("mgpt-eval: error:") and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_an_evaluator_without_tagger_gets_one_fitted_on_the_train_split(inputs, tmp_path):
    from mgpt.evaluator.checkpoint import load_evaluator

    shards, evaluator, _ = inputs
    model, vocab, normalizer, _ = _parts(load_evaluator(evaluator))
    untagged = save_evaluator(tmp_path / "untagged", model, vocab, normalizer, tagger=None)
    assert load_evaluator(untagged).tagger is None
    assert _run(shards, untagged, None, tmp_path / "out", "--tasks", "m2t") == 0
    report = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert report["results"]["m2t"][REAL_ROW]["r_precision_top3"]["mean"] > 0


def test_argparse_errors_also_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--length", "sometimes"])
    assert exc.value.code == 2


def test_console_script_is_declared():
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    assert 'mgpt-eval = "mgpt.eval.app:main"' in text


def _official_files(folder: Path, normalizer) -> Path:
    """A checkpoint in the official T2M layout (names mapped back), word files and eval_meta stats."""
    import pickle

    import numpy as np
    import torch

    from mgpt.evaluator.config import EvaluatorConfig
    from mgpt.evaluator.model import EvaluatorModel
    from mgpt.evaluator.official import OFFICIAL_NAME_MAP

    words = ["sos", "eos", "unk", "a", "person", "walk", "kick", "left", "right", "jump"]
    folder.mkdir()
    (folder / "our_vab_words.pkl").write_bytes(pickle.dumps(words))
    np.save(folder / "our_vab_data.npy", np.random.default_rng(0).normal(size=(len(words), 300)).astype(np.float32))
    torch.manual_seed(0)
    model = EvaluatorModel(EvaluatorConfig(), vocab_size=len(words))
    checkpoint: dict = {net: {} for net in OFFICIAL_NAME_MAP}
    for name, value in model.state_dict().items():
        net, _, rest = name.partition(".")
        if net in OFFICIAL_NAME_MAP:
            old, new = next((o, n) for o, n in OFFICIAL_NAME_MAP[net].items() if rest == n or rest.startswith(n))
            checkpoint[net][old + rest[len(new) :]] = value
    torch.save(checkpoint, folder / "finest.tar")
    (folder / "eval_meta").mkdir()
    np.save(folder / "eval_meta" / "mean.npy", normalizer.mean.astype(np.float32))
    np.save(folder / "eval_meta" / "std.npy", 2.0 * normalizer.std.astype(np.float32))
    return folder


def test_official_evaluator_with_its_own_statistics(inputs, tmp_path):
    from mgpt.data.loader import ShardSet
    from mgpt.evaluator.checkpoint import load_official_bundle

    shards, _evaluator, _ = inputs
    official = _official_files(tmp_path / "official", ShardSet(shards).normalizer())
    loaded = load_official_bundle(official / "finest.tar", official, official / "eval_meta")
    assert (loaded.normalizer.std == 2.0 * ShardSet(shards).normalizer().std.astype("float32")).all()
    args = [
        "--shards",
        str(shards),
        "--official-evaluator",
        str(official / "finest.tar"),
        "--glove",
        str(official),
        "--eval-meta",
        str(official / "eval_meta"),
        "--out",
        str(tmp_path / "out"),
        "--tasks",
        "t2m",
        *SMALL,
        "--replications",
        "1",
    ]
    assert main(args) == 0
    report = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert report["protocol"]["evaluator"].endswith("finest.tar")
    assert report["results"]["t2m"][REAL_ROW]["diversity"]["mean"] > 0


def test_tokenizer_checkpoint_gives_table8(inputs, tmp_path):
    import torch
    from bundle_testing import tiny_normalizer, tiny_vq

    from mgpt.checkpoint.dcp import save_sharded
    from mgpt.vq.checkpoint import TOKENIZER_FILE, tokenizer_description

    shards, evaluator, _ = inputs
    holder = torch.nn.Module()  # the tokenizer stage keeps its model as `self.model`
    holder.model = tiny_vq()
    description = tokenizer_description(holder.model, tiny_normalizer(), "humanml3d")
    checkpoint = tmp_path / "checkpoints" / "step-00000001"
    checkpoint.parent.mkdir()
    save_sharded(checkpoint, holder, [], {}, {TOKENIZER_FILE: json.dumps(description)})
    args = [
        "--shards",
        str(shards),
        "--evaluator",
        str(evaluator),
        "--tokenizer",
        str(tmp_path),
        "--name",
        "tiny-vq",
        "--tasks",
        "reconstruction",
        "--out",
        str(tmp_path / "out"),
        *SMALL,
    ]
    assert main(args) == 0
    report = json.loads((tmp_path / "out" / "metrics.json").read_text())
    row = report["results"]["reconstruction"]["tiny-vq"]
    assert row["mpjpe"]["mean"] > 0 and row["used_codes"]["mean"] >= 1
    assert "| tiny-vq |" in (tmp_path / "out" / "tables.md").read_text()


def test_the_bundle_model_card_gets_the_results(inputs, evaluated):
    from huggingface_hub import ModelCard

    card = ModelCard.load(inputs[2] / "README.md")
    report = json.loads((evaluated / "metrics.json").read_text())
    assert card.data.library_name == "mgpt"
    fid = [r for r in card.data.eval_results if r.task_type == "text-to-motion" and r.metric_type == "fid"]
    assert len(fid) == 1
    assert fid[0].metric_value == pytest.approx(report["results"]["t2m"]["MotionGPT"]["fid"]["mean"], abs=1e-6)
    assert "## Evaluation" in card.text and "| MotionGPT |" in card.text


def test_reconstruction_runs_without_an_evaluator(inputs, tmp_path, capsys):
    shards, evaluator, bundle = inputs
    base = ["--shards", str(shards), "--bundle", str(bundle), "--tasks", "reconstruction", *SMALL]
    assert main([*base, "--out", str(tmp_path / "bare")]) == 0
    printed = capsys.readouterr().out
    assert "FID and Diversity need an evaluator" in printed
    bare = json.loads((tmp_path / "bare" / "metrics.json").read_text())
    row = bare["results"]["reconstruction"]["MotionGPT"]
    assert REAL_ROW not in bare["results"]["reconstruction"] and bare["protocol"]["evaluator"] is None
    assert row["fid"] is None and row["diversity"] is None
    assert all(row[m]["mean"] > 0 for m in ("mpjpe", "pa_mpjpe", "accl", "perplexity", "used_codes"))
    table = (tmp_path / "bare" / "tables.md").read_text()
    assert "| MotionGPT |" in table and "| - | - |" in table
    # With an evaluator the same clips give the same joint errors, plus FID and Diversity.
    assert main([*base, "--evaluator", str(evaluator), "--out", str(tmp_path / "full")]) == 0
    full = json.loads((tmp_path / "full" / "metrics.json").read_text())["results"]["reconstruction"]["MotionGPT"]
    assert full["mpjpe"]["mean"] == pytest.approx(row["mpjpe"]["mean"]) and full["fid"] is not None
    # The generation tasks still need one.
    assert main([*base[: -len(SMALL)], "--tasks", "t2m,reconstruction", "--out", str(tmp_path / "x"), *SMALL]) == 2
