"""The `mgpt` command on a tiny bundle: every verb, every output format, every kind of bad input
(exit 2, one line on stderr, no traceback), checkpoint export, and a fast `--help`."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bundle_testing import random_features, tiny_motiongpt, write_training_checkpoints
from PIL import Image

from mgpt.bundle import MotionGPT
from mgpt.cli import VERBS, main
from mgpt.export import read_bvh_joints
from mgpt.hashing import folder_sha256
from mgpt.motion import features_to_joints

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model():
    return tiny_motiongpt()


@pytest.fixture(scope="module")
def files(model, tmp_path_factory):
    """The bundle and a few motion files, shared by the tests of this module."""
    root = tmp_path_factory.mktemp("cli")
    bundle = model.save_pretrained(root / "bundle")
    features = random_features(40)
    paths = {"bundle": bundle, "features": root / "m.npy", "joints": root / "m.joints.npy"}
    np.save(paths["features"], features)
    np.save(paths["joints"], features_to_joints(features, skeleton="humanml3d").astype(np.float32))
    return paths


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_help_is_fast_and_needs_no_torch():
    script = (
        "import sys, time, contextlib, io\n"
        "start = time.perf_counter()\n"
        "from mgpt.cli import main, VERBS\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    codes = [main(['--help'])] + [main([verb, '--help']) for verb in VERBS]\n"
        "print(codes, 'torch' in sys.modules, time.perf_counter() - start)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    codes, torch_loaded, seconds = done.stdout.rsplit(" ", 2)
    assert codes == str([0] * (len(VERBS) + 1)) and torch_loaded == "False", done.stderr
    assert float(seconds) < 1.0


def test_every_verb_documents_examples(capsys):
    for verb in VERBS:
        code, out, _ = run([verb, "--help"], capsys)
        assert code == 0 and "examples:" in out and f"mgpt {verb}" in out


def test_generate_writes_every_format(files, tmp_path, capsys):
    outs = [tmp_path / n for n in ("w.gif", "w.npy", "w.joints.npy", "w.bvh", "w.png")]
    code, out, err = run(
        [
            "generate",
            "a person waves the right hand",
            "--seconds",
            2,
            "--model",
            files["bundle"],
            *[x for o in outs for x in ("-o", o)],
        ],
        capsys,
    )
    assert code == 0, err
    assert out.count("wrote") == 5 and "40 frames" in out
    with Image.open(outs[0]) as gif:
        assert gif.n_frames == 40
    features, joints = np.load(outs[1]), np.load(outs[2])
    assert features.shape == (40, 263) and joints.shape == (40, 22, 3)
    np.testing.assert_allclose(joints, features_to_joints(features, skeleton="humanml3d"), atol=1e-5)
    assert read_bvh_joints(outs[3]).shape == (40, 22, 3)
    assert Image.open(outs[4]).format == "PNG"


def test_generate_n_numbers_the_files_and_follows_the_seed(files, tmp_path, capsys):
    args = ["generate", "someone jumps", "-n", 3, "--seed", 4, "--model", files["bundle"]]
    assert run([*args, "-o", tmp_path / "a.npy", "-o", tmp_path / "a.joints.npy"], capsys)[0] == 0
    expected = [f"a_{i}{suffix}" for i in range(3) for suffix in (".joints.npy", ".npy")]
    assert sorted(p.name for p in tmp_path.iterdir()) == expected
    assert run([*args, "-o", tmp_path / "b.npy"], capsys)[0] == 0
    for i in range(3):
        np.testing.assert_array_equal(np.load(tmp_path / f"a_{i}.npy"), np.load(tmp_path / f"b_{i}.npy"))


def test_caption_prints_the_models_caption(files, model, capsys):
    expected = model.caption(np.load(files["features"])).text
    for key in ("features", "joints"):
        code, _out, err = run(["caption", files[key], "--model", files["bundle"]], capsys)
        assert code == 0, err
    assert run(["caption", files["features"], "--model", files["bundle"]], capsys)[1].strip() == expected


def test_predict_and_inbetween_write_whole_motions(files, tmp_path, capsys):
    code, out, err = run(
        ["predict", files["features"], "--seconds", 1, "-o", tmp_path / "p.npy", "--model", files["bundle"]], capsys
    )
    assert code == 0, err
    assert np.load(tmp_path / "p.npy").shape == (60, 263) and "40 given, 20 generated" in out
    code, out, err = run(
        ["inbetween", files["features"], "--keep", 0.2, "-o", tmp_path / "i.gif", "--model", files["bundle"]], capsys
    )
    assert code == 0, err
    with Image.open(tmp_path / "i.gif") as gif:
        assert gif.n_frames == 40
    assert "16 given, 24 generated" in out


def test_ask_prints_text_or_writes_motion(files, tmp_path, capsys):
    code, out, err = run(
        [
            "ask",
            "What is done in <motion> ?",
            "--motion",
            files["features"],
            "--answer",
            "text",
            "--model",
            files["bundle"],
        ],
        capsys,
    )
    assert code == 0 and out.strip(), err
    code, out, err = run(
        ["ask", "Show a cartwheel", "--answer", "motion", "-o", tmp_path / "c.npy", "--model", files["bundle"]], capsys
    )
    assert code == 0 and (tmp_path / "c.npy").is_file(), err


def test_generate_bounds_the_length_and_info_lists_the_decoding(files, tmp_path, capsys):
    code, out, err = run(
        [
            "generate",
            "a person dances",
            "--max-seconds",
            "1.1",
            "--seed",
            3,
            "-o",
            tmp_path / "d.npy",
            "--model",
            files["bundle"],
        ],
        capsys,
    )
    assert code == 0, err
    assert np.load(tmp_path / "d.npy").shape[0] <= 22  # 1.1 s at 20 fps: at most 5 codes of 4 frames
    code, _, err = run(
        [
            "generate",
            "walk",
            "--seconds",
            "2",
            "--min-seconds",
            "1",
            "-o",
            tmp_path / "x.npy",
            "--model",
            files["bundle"],
        ],
        capsys,
    )
    assert code == 2 and "not both" in err
    code, out, _ = run(["info", "--model", files["bundle"]], capsys)
    decoding = next(line for line in out.splitlines() if line.startswith("decoding"))
    assert "sample (top-k 50, top-p 1, temperature 1): t2m," in decoding and "greedy: m2t," in decoding


def test_model_comes_from_the_environment(files, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MGPT_MODEL", str(files["bundle"]))
    code, out, _ = run(["info"], capsys)
    assert code == 0 and "humanml3d" in out and "9.8 s" in out
    monkeypatch.delenv("MGPT_MODEL")
    monkeypatch.chdir(tmp_path)  # no ./runs/quickstart/bundle here
    code, _, err = run(["info"], capsys)
    assert code == 2 and "runs/quickstart/bundle" in err


def test_render_and_motion_export(files, tmp_path, capsys):
    assert run(["render", files["features"], files["joints"], "-o", tmp_path / "r.gif"], capsys)[0] == 0
    with Image.open(tmp_path / "r.gif") as gif:
        assert gif.n_frames == 40
    assert run(["render", files["features"], "-o", tmp_path / "r.png"], capsys)[0] == 0
    assert run(["export", files["features"], "-o", tmp_path / "m.bvh"], capsys)[0] == 0
    joints = features_to_joints(np.load(files["features"]), skeleton="humanml3d")
    assert read_bvh_joints(tmp_path / "m.bvh").shape == joints.shape
    assert run(["export", files["features"], "-o", tmp_path / "e.joints.npy"], capsys)[0] == 0
    np.testing.assert_allclose(np.load(tmp_path / "e.joints.npy"), joints, atol=1e-5)
    assert run(["export", files["joints"], "-o", tmp_path / "e.npy"], capsys)[0] == 0
    assert np.load(tmp_path / "e.npy").shape == (39, 263)


def test_export_consolidates_sharded_checkpoints(model, tmp_path, capsys):
    lm_run, vq_run = write_training_checkpoints(tmp_path, model)
    code, _out, err = run(["export", lm_run, "--vq", vq_run, "-o", tmp_path / "b"], capsys)
    assert code == 0, err
    exported = MotionGPT.from_pretrained(tmp_path / "b", device="cpu")
    for seconds in (None, 2.0):
        a, b = (m.generate("a man walks", seconds=seconds, mode="greedy")[0] for m in (model, exported))
        assert a.token_ids == b.token_ids
        np.testing.assert_array_equal(a.features, b.features)
    sampled = [m.generate("someone jumps", n=3, seed=2) for m in (model, exported)]
    assert [r.token_ids for r in sampled[0]] == [r.token_ids for r in sampled[1]]
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    roles = {s["role"]: s for s in manifest["sources"]}
    lm_source, vq_source = roles["language_model"], roles["motion_tokenizer"]
    assert lm_source["path"].endswith("step-00000050") and lm_source["stage"] == "instruct"
    assert vq_source["path"].endswith("step-00000030")
    # The same folder hash as a token-shard manifest records for its tokenizer.
    assert vq_source["sha256"] == folder_sha256(vq_source["path"])
    assert exported.spec.stage == "instruct" and exported.spec.tasks == model.spec.tasks
    # Without --vq the LM run's tokenizer_ckpt is used; an existing bundle needs --force.
    assert run(["export", lm_run / "checkpoints", "-o", tmp_path / "b"], capsys)[0] == 2
    assert run(["export", lm_run / "checkpoints", "-o", tmp_path / "b", "--force"], capsys)[0] == 0


def test_export_without_tokenizer_json_reads_the_shard_statistics(model, tmp_path, capsys):
    lm_run, vq_run = write_training_checkpoints(tmp_path, model, tokenizer_json=False)
    assert run(["export", lm_run, "-o", tmp_path / "b"], capsys)[0] == 0
    np.testing.assert_allclose(MotionGPT.from_pretrained(tmp_path / "b").normalizer.std, model.normalizer.std)
    shutil.rmtree(tmp_path / "shards")
    code, _, err = run(["export", lm_run, "-o", tmp_path / "c"], capsys)
    assert code == 2 and "--stats" in err
    stats = model.normalizer.save(tmp_path / "stats.npz")
    assert run(["export", lm_run, "-o", tmp_path / "c", "--stats", stats], capsys)[0] == 0
    code, _, err = run(["export", vq_run, "--vq", lm_run, "-o", tmp_path / "d"], capsys)
    assert code == 2 and "tokenizer (vqvae) checkpoint" in err
    (vq_run / "checkpoints" / "step-00000030" / "COMPLETE").unlink()
    code, _, err = run(["export", lm_run, "-o", tmp_path / "d"], capsys)
    assert code == 2 and "no complete checkpoint" in err


@pytest.fixture(scope="module")
def bad_files(files, tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    np.save(root / "shape.npy", np.zeros((40, 10), np.float32))
    np.save(root / "nan.npy", np.full((40, 263), np.nan, np.float32))
    np.save(root / "kit.npy", np.zeros((40, 251), np.float32))
    np.save(root / "short.npy", np.zeros((2, 263), np.float32))
    np.save(root / "objects.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (root / "garbage.npy").write_bytes(b"not a numpy file")
    return root


BAD = [
    (["generate", "", "-o", "{tmp}/a.gif"], "prompt is empty"),
    (["generate", "   ", "-o", "{tmp}/a.gif"], "prompt is empty"),
    (["generate", "walk", "--seconds", "0", "-o", "{tmp}/a.gif"], "positive"),
    (["generate", "walk", "--seconds", "-3", "-o", "{tmp}/a.gif"], "positive"),
    (["generate", "walk", "--seconds", "nan", "-o", "{tmp}/a.gif"], "positive"),
    (["generate", "walk", "--seconds", "12", "-o", "{tmp}/a.gif"], "9.8 s"),
    (["generate", "walk", "-n", "0", "-o", "{tmp}/a.gif"], "-n must be"),
    (["generate", "walk", "-o", "{tmp}/a.txt"], "must end in"),
    (["generate", "walk", "-o", "{tmp}/missing/a.gif"], "does not exist"),
    (["generate", "walk", "-o", "{tmp}/a.mp4"], "ffmpeg"),
    (["generate", "walk", "--temperature", "0", "--sample", "-o", "{tmp}/a.gif"], "temperature"),
    (["caption", "{bad}/shape.npy"], "not a motion"),
    (["caption", "{bad}/nan.npy"], "NaN"),
    (["caption", "{bad}/kit.npy"], "kit motion"),
    (["caption", "{bad}/short.npy"], "at least 4"),
    (["caption", "{bad}/objects.npy"], "cannot read"),
    (["caption", "{bad}/garbage.npy"], "cannot read"),
    (["caption", "{bad}/absent.npy"], "does not exist"),
    (["caption", "{bad}/shape.npy", "--skeleton", "kit"], "for skeleton 'kit'"),
    (["predict", "{files}", "--seconds", "30", "-o", "{tmp}/p.gif"], "longest motion"),
    (["inbetween", "{files}", "--keep", "0.7", "-o", "{tmp}/i.gif"], "--keep"),
    (["ask", "describe <motion>"], "no motion was given"),
    (["render", "{bad}/nan.npy", "-o", "{tmp}/r.gif"], "NaN"),
    (["render", "{files}", "-o", "{tmp}/r.bvh"], "render writes"),
    (["export", "{bad}/absent_dir", "-o", "{tmp}/x"], "does not exist"),
    (["export", "{files}", "-o", "{tmp}/x.gif"], "mgpt render"),
    (["export", "{files}", "-o", "{tmp}/x.bvh", "--skip-sha256"], "apply to checkpoint export"),
    (["generate", "walk", "-o", "{tmp}/a.gif", "--device", "bogus"], "is not a device"),
    (["caption", "{files}", "--device", "cuda:99"], "--device cuda:99"),
]


@pytest.mark.parametrize("argv, message", BAD, ids=[" ".join(a[:2]) + f" #{i}" for i, (a, _) in enumerate(BAD)])
def test_bad_input_exits_2_with_one_line(argv, message, files, bad_files, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PATH", "")  # no ffmpeg, whatever this machine has
    values = {"tmp": tmp_path, "bad": bad_files, "files": files["features"]}
    args = [a.format(**values) for a in argv]
    if args[0] not in ("render", "export"):
        args += ["--model", str(files["bundle"])]
    code, _, err = run(args, capsys)
    assert code == 2 and message in err, err
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"mgpt {args[0]}: error:")


def test_missing_bundle_is_a_clear_error(tmp_path, capsys):
    code, _, err = run(["generate", "walk", "-o", tmp_path / "a.gif", "--model", tmp_path / "nope"], capsys)
    assert code == 2 and "does not exist" in err and "mgpt export" in err


def test_console_run_shows_no_traceback_and_loads_no_training_stack(files, bad_files, tmp_path):
    """One fresh interpreter: a good generate, a corrupted bundle, a NaN motion; then which
    modules the loading path imported."""
    broken = Path(shutil.copytree(files["bundle"], tmp_path / "broken"))
    (broken / "vq.safetensors").write_bytes(b"\0" * 64)
    script = (
        "import sys, json\n"
        "from mgpt.cli import main\n"
        f"codes = [main(['generate', 'a man walks', '--seconds', '1', '-o', {str(tmp_path / 'g.npy')!r},"
        f" '--model', {str(files['bundle'])!r}]),\n"
        f"         main(['generate', 'walk', '-o', {str(tmp_path / 'x.gif')!r}, '--model', {str(broken)!r}]),\n"
        f"         main(['caption', {str(bad_files / 'nan.npy')!r}, '--model', {str(files['bundle'])!r}])]\n"
        "roots = {name.split('.')[0] for name in sys.modules}\n"
        "print(json.dumps({'codes': codes, 'training': sorted(roots & {'lightning', 'pytorch_lightning',"
        " 'lightning_fabric', 'hydra', 'omegaconf'}), 'mgpt_train': 'mgpt.train' in sys.modules}))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report == {"codes": [0, 2, 2], "training": [], "mgpt_train": False}
    errors = done.stderr.strip().splitlines()
    assert len(errors) == 2 and "vq.safetensors does not match" in errors[0] and "NaN" in errors[1]
