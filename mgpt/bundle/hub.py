"""Bundles on the Hugging Face Hub: a repo id resolves to a local snapshot folder through
huggingface_hub (the network when it answers, else the local Hub cache), and a bundle folder is
uploaded as one commit.

    MotionGPT.from_pretrained("someone/motiongpt-base", revision="v1", cache_dir="/data/hub")
    model.push_to_hub("someone/motiongpt-base")
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from huggingface_hub import HfApi, snapshot_download
from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError, OfflineModeIsEnabled

from mgpt.bundle.errors import BundleError


def looks_like_repo_id(name: str) -> bool:
    """'owner/name' that is not a path on this machine (a plain 'name' stays a folder name, so a
    mistyped folder never sends a request to the Hub)."""
    if Path(name).expanduser().exists() or name.startswith((".", "/", "~")) or name.count("/") != 1:
        return False
    return all(part and not part.startswith(".") for part in name.split("/"))


def resolve_bundle(
    name_or_path: str | Path,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    local_files_only: bool = False,
) -> Path:
    """A local bundle folder for a folder path or a Hub repo id (downloaded, or from the cache offline)."""
    text = str(name_or_path)
    if not looks_like_repo_id(text):
        return Path(text).expanduser()

    try:
        # huggingface_hub itself falls back to the cached snapshot of `revision` when the Hub
        # cannot be reached (or HF_HUB_OFFLINE=1), and raises LocalEntryNotFoundError when the
        # cache lacks it too.
        return Path(
            snapshot_download(repo_id=text, revision=revision, cache_dir=cache_dir, local_files_only=local_files_only)
        )
    except (LocalEntryNotFoundError, OfflineModeIsEnabled) as err:
        where = f"cache {cache_dir}" if cache_dir else "the local Hub cache"
        raise BundleError(
            f"no bundle folder {text}, and Hub model {text!r} (revision {revision or 'main'}) is "
            f"neither reachable nor in {where}: connect once to download it, or pass a bundle "
            f"folder ({type(err).__name__})"
        ) from None
    except (HfHubHTTPError, OSError, ValueError) as err:
        raise BundleError(f"cannot get model {text!r} from the Hub: {' '.join(str(err).split())}") from None


def push_folder(
    folder: Path,
    repo_id: str,
    *,
    private: bool | None = None,
    token: str | None = None,
    revision: str | None = None,
    commit_message: str = "Upload mgpt bundle",
    api: Any = None,
) -> str:
    """Create `repo_id` if needed and upload `folder` as one commit; returns the commit URL.
    `api`: a huggingface_hub.HfApi (tests pass a stand-in; nothing else calls the Hub)."""
    if api is None:
        api = HfApi(token=token)
    api.create_repo(repo_id=repo_id, private=private, exist_ok=True, repo_type="model")
    info = api.upload_folder(
        folder_path=str(folder), repo_id=repo_id, repo_type="model", revision=revision, commit_message=commit_message
    )
    return str(getattr(info, "commit_url", info))
