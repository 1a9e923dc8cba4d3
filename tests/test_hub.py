"""Bundles on the Hugging Face Hub without the network: the model card parses with
huggingface_hub, a pushed bundle in a local Hub cache layout loads by repo id offline (also at a
revision), and a repo id that neither the network nor the cache has is one clear error."""

from __future__ import annotations

import shutil
from pathlib import Path

import huggingface_hub
import pytest
from bundle_testing import tiny_motiongpt
from huggingface_hub import ModelCard

from mgpt.bundle import BundleError, MotionGPT
from mgpt.bundle.hub import looks_like_repo_id

COMMIT = "0123456789abcdef0123456789abcdef01234567"


class LocalHub:
    """Stands in for huggingface_hub.HfApi: an upload becomes a commit in the cache layout that
    huggingface_hub reads (models--owner--name/refs/<branch>, snapshots/<commit>/...)."""

    def __init__(self, cache: Path) -> None:
        self.cache, self.created = cache, []

    def create_repo(self, repo_id: str, private=None, exist_ok=False, repo_type="model"):
        self.created.append((repo_id, private))

    def upload_folder(self, folder_path: str, repo_id: str, repo_type: str, revision, commit_message: str):
        repo = self.cache / f"models--{repo_id.replace('/', '--')}"
        shutil.copytree(folder_path, repo / "snapshots" / COMMIT)
        (repo / "refs").mkdir(parents=True, exist_ok=True)
        (repo / "refs" / (revision or "main")).write_text(COMMIT)
        return f"https://huggingface.co/{repo_id}/commit/{COMMIT}"


@pytest.fixture
def offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)


@pytest.fixture(scope="module")
def model():
    return tiny_motiongpt()


def test_the_bundle_has_a_hub_model_card(model, tmp_path):
    folder = model.save_pretrained(tmp_path / "motiongpt-tiny")
    card = ModelCard.load(folder / "README.md")
    assert card.data.library_name == "mgpt"
    assert {"text-to-motion", "motion-captioning"} <= set(card.data.tags)
    assert card.data.datasets == ["HumanML3D"] and card.data.model_name == "motiongpt-tiny"
    assert "MotionGPT.from_pretrained" in card.text
    MotionGPT.from_pretrained(folder, device="cpu")  # the card is outside the hashed files


def test_a_pushed_bundle_loads_by_repo_id_offline(model, tmp_path, offline):
    hub = LocalHub(tmp_path / "hub")
    url = model.push_to_hub("someone/motiongpt-tiny", private=True, api=hub)
    assert url.endswith(COMMIT) and hub.created == [("someone/motiongpt-tiny", True)]
    loaded = MotionGPT.from_pretrained("someone/motiongpt-tiny", cache_dir=tmp_path / "hub", device="cpu")
    assert loaded.spec.to_dict() == model.spec.to_dict()
    at_commit = MotionGPT.from_pretrained(
        "someone/motiongpt-tiny", revision=COMMIT, cache_dir=tmp_path / "hub", device="cpu"
    )
    assert at_commit.vocab.codebook_size == model.vocab.codebook_size
    snapshot = tmp_path / "hub" / "models--someone--motiongpt-tiny" / "snapshots" / COMMIT
    assert ModelCard.load(snapshot / "README.md").data.library_name == "mgpt"


def test_a_repo_id_neither_online_nor_cached_is_one_clear_error(tmp_path, offline):
    with pytest.raises(BundleError, match="neither reachable nor in cache") as err:
        MotionGPT.from_pretrained("someone/not-there", cache_dir=tmp_path / "empty", device="cpu")
    assert "\n" not in str(err.value) and "someone/not-there" in str(err.value)


def test_paths_are_never_taken_for_repo_ids(tmp_path):
    (tmp_path / "owner").mkdir()
    assert looks_like_repo_id("someone/motiongpt-base")
    for name in ("runs/quickstart/bundle", "./x/y", "/abs/path", "bundle", str(tmp_path / "owner"), "~/m"):
        assert not looks_like_repo_id(name), name
