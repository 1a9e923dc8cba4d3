"""Every shipped config composes against the structured defaults (typos in YAML keys fail here)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

import mgpt.train.app  # noqa: F401  (registers the structured base config)

CONF = Path(__file__).resolve().parents[1] / "conf"
GROUPS = ["stage", "model/vq", "model/lm", "model/evaluator", "data", "trainer", "logger", "experiment"]


def _options(group: str) -> list[str]:
    folder = CONF / group
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


CASES = [(g, o) for g in GROUPS for o in _options(g)]


@pytest.fixture(autouse=True)
def _fresh_hydra():
    GlobalHydra.instance().clear()
    yield
    GlobalHydra.instance().clear()


@pytest.mark.parametrize("group,option", CASES, ids=[f"{g}={o}" for g, o in CASES])
def test_every_config_option_composes(group, option):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"{group}={option}"])
    # Resolving everything catches bad interpolations; the structured schema catches bad keys/types.
    OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    assert OmegaConf.select(cfg, group.replace("/", ".")) is not None or group in ("stage", "experiment")


def test_unknown_key_is_rejected():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        with pytest.raises(Exception, match="not_a_field"):
            compose(config_name="config", overrides=["trainer.not_a_field=1"])
