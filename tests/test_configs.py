"""Every shipped config composes against the structured defaults (typos in YAML keys fail here)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from mgpt.motion.skeleton import get_skeleton

CONF = Path(__file__).resolve().parents[1] / "mgpt" / "conf"
GROUPS = [
    "stage",
    "model/vq",
    "model/codes",
    "model/lm",
    "model/evaluator",
    "data",
    "trainer",
    "logger",
    "recipe",
    "experiment",
]


def _options(group: str) -> list[str]:
    folder = CONF / group
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


CASES = [(g, o) for g in GROUPS for o in _options(g)]


@pytest.fixture(autouse=True)
def _fresh_hydra():
    GlobalHydra.instance().clear()
    yield
    GlobalHydra.instance().clear()


def _package(group: str, text: str) -> str:
    """Where an option file's values land: its `# @package` line, else the group's path."""
    first = text.splitlines()[0] if text else ""
    package = first.removeprefix("# @package ").strip() if first.startswith("# @package ") else group.replace("/", ".")
    return "" if package == "_global_" else package


def _leaves(node, prefix: str):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, f"{prefix}.{key}" if prefix else str(key))
    else:
        yield prefix, node


@pytest.mark.parametrize("group,option", CASES, ids=[f"{g}={o}" for g, o in CASES])
def test_every_config_option_composes(group, option):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"{group}={option}"])
    # Resolving everything catches bad interpolations; the structured schema catches bad keys/types.
    OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    # Every value the option file sets is the composed value (nothing later in the merge order undoes it).
    text = (CONF / group / f"{option}.yaml").read_text()
    values = {k: v for k, v in OmegaConf.to_container(OmegaConf.create(text)).items() if k != "defaults"}
    composed = dict(_leaves(OmegaConf.to_container(cfg, resolve=False), ""))  # interpolations unresolved
    for path, value in _leaves(values, _package(group, text)):
        assert composed[path] == value, path


def test_unknown_key_is_rejected():
    with (
        initialize_config_dir(config_dir=str(CONF), version_base="1.3"),
        pytest.raises(ConfigCompositionException, match="not_a_field"),
    ):
        compose(config_name="config", overrides=["trainer.not_a_field=1"])


def test_a_tasks_decoding_is_set_from_the_command_line():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=["model.lm.decoding.tasks.m2t.mode=beam", "model.lm.decoding.tasks.t2m.top_k=10"],
        )
    decoding = OmegaConf.to_object(cfg.model.lm).decoding
    assert decoding.for_task("m2t", "text").mode == "beam" and decoding.for_task("m2length", "text").mode == "greedy"
    assert decoding.for_task("t2m", "motion").top_k == 10 and decoding.for_task("t2m_frames", "motion").top_k == 50
    with (
        pytest.raises(ConfigCompositionException, match="nucleus"),
        initialize_config_dir(config_dir=str(CONF), version_base="1.3"),
    ):
        compose(config_name="config", overrides=["model.lm.decoding.tasks.m2t.mode=nucleus"])


def test_a_typo_in_a_choice_fails_at_composition():
    with (
        initialize_config_dir(config_dir=str(CONF), version_base="1.3"),
        pytest.raises(ConfigCompositionException, match="instruct.sampling=balance") as err,
    ):
        compose(config_name="config", overrides=["instruct.sampling=balance"])
    assert "expected one of [balanced, natural]" in str(err.value.__cause__)


def test_the_frame_arithmetic_of_the_defaults_agrees():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        run = OmegaConf.to_object(compose(config_name="config", overrides=["model/vq=base"]))
    frames_per_code, lm = run.model.vq.frames_per_code, run.model.lm
    assert lm.frames_per_code == frames_per_code and lm.fps == get_skeleton("humanml3d").fps
    # An answer of no requested length is at most the longest training motion, and not a code shorter.
    assert lm.decoding.max_motion_codes * frames_per_code <= run.data.max_frames
    assert (lm.decoding.max_motion_codes + 1) * frames_per_code > run.data.max_frames


def test_task_weights_are_added_with_a_plus():
    # instruct.task_weights starts empty, so its keys are new to Hydra: one key or a whole dict.
    for override in ("+instruct.task_weights.t2m=3", "+instruct.task_weights={t2m:3,m2t:2}"):
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose(config_name="config", overrides=[override])
        weights = OmegaConf.to_object(cfg.instruct).task_weights
        assert weights["t2m"] == 3.0 and isinstance(weights["t2m"], float)
    with (
        initialize_config_dir(config_dir=str(CONF), version_base="1.3"),
        pytest.raises(ConfigCompositionException, match=r"\+instruct\.task_weights"),
    ):
        compose(config_name="config", overrides=["instruct.task_weights.t2m=3"])
