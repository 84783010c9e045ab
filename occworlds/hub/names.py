"""What a model's name stands for, never guessed: ``hf-hub:org/name[@revision]`` is a Hub repository, a
zoo name (``architecture.tag``, ``occworlds zoo list``) a catalogue entry, and anything else a local
file or folder, which must exist."""

from __future__ import annotations

from pathlib import Path

from .._utils import did_you_mean
from ..errors import InputError, MissingFileError
from .download import HUB_PREFIX, check_revision, hub_snapshot, parse_hub_name
from .zoo import default_zoo

__all__ = ["DOWNLOAD_OPTIONS", "resolve"]

DOWNLOAD_OPTIONS = ("revision", "cache_dir", "force_download", "local_files_only", "token")  # resolve()'s


def resolve(
    name_or_path: str | Path,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> Path:
    """The local folder (or lone weights file) a name stands for, downloading it if needed.

    ``hf-hub:org/name[@revision]`` (or `revision`): a Hub repository, from the cache when it is there.
    A zoo name (``occworlds zoo list``): its pinned weights, their sha256 checked. Anything else: a local
    file or folder, which must exist; nothing is guessed.
    """
    download = {"cache_dir": cache_dir, "force_download": force_download, "local_files_only": local_files_only}
    name = str(name_or_path)
    if isinstance(name_or_path, str) and name.startswith(HUB_PREFIX):
        repo_id, pinned = parse_hub_name(name)
        check_revision(revision)
        if pinned and revision and pinned != revision:
            raise InputError(f"{name!r} pins revision {pinned!r} but revision={revision!r} was passed: give one.")
        return hub_snapshot(repo_id, pinned or revision, token=token, **download)
    catalogue = default_zoo()
    if isinstance(name_or_path, str) and name in catalogue:
        if revision is not None:
            raise InputError(f"The zoo pins {name}'s revision; to load another, name it as hf-hub:org/name@revision.")
        return catalogue.resolve(name, token=token, **download)
    path = Path(name_or_path).expanduser()
    if path.exists():
        return path
    message = f"No such file or folder: {path}."
    if isinstance(name_or_path, str) and "/" not in name:
        message += f" Nor is it a zoo name (occworlds zoo list).{did_you_mean(name, catalogue.names())}"
    elif isinstance(name_or_path, str) and name.count("/") == 1 and not name.startswith((".", "/", "~")):
        message += f" A Hugging Face repository is written {HUB_PREFIX}{name}."
    raise MissingFileError(message)
