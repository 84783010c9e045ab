"""Files from the Hugging Face Hub: one file or a model's snapshot, from the cache when it is there,
at a revision checked before anything is asked of the Hub."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from huggingface_hub import hf_hub_download
from huggingface_hub.errors import (
    EntryNotFoundError,
    GatedRepoError,
    LocalEntryNotFoundError,
    RepositoryNotFoundError,
    RevisionNotFoundError,
)

from .._utils import printable, shell_command
from .._version import __version__
from ..errors import InputError
from .format import CheckpointError

__all__ = ["HUB_PREFIX", "check_revision", "hub_download", "hub_snapshot", "parse_hub_name"]

HUB_PREFIX = "hf-hub:"

# A branch, tag or commit as git and the Hub allow, and nothing that could lead out of a cache folder:
# A branch, tag or commit as git and the Hub allow, and nothing that could lead out of a cache folder:
# components of letters, digits, '.', '_' and '-' starting with a letter or digit, joined by single '/'
# (refs/pr/1); no '..', no leading '/' or '-', no backslash, no control character.
REVISION = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*")

REPO_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*")


def check_revision(revision: str | None) -> str | None:
    """`revision` if it is a branch, tag or commit the Hub allows (or None); otherwise a ``ValueError``
    before anything is asked of the Hub or written to the cache (``..`` in a revision would lead the
    cache's ref file out of its folder)."""
    if revision is None:
        return None
    if not isinstance(revision, str) or not REVISION.fullmatch(revision) or ".." in revision or len(revision) > 255:
        raise InputError(
            f"The revision {printable(repr(revision))} is not a branch, tag or commit: use a name of letters, digits, "
            "'.', '_', '-' and '/' without '..' (main, v1.0, refs/pr/1) or a 40-character commit hash."
        )
    if revision.endswith((".lock", ".")):
        raise InputError(f"The revision {revision!r} cannot be a git ref (it ends in '.lock' or '.').")
    return revision


def hub_download(
    repo_id: str,
    filename: str,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> Path:
    """One file of a Hugging Face repo, from the local cache when it is there (with a pinned 40-hex
    revision, without any network call), else downloaded. Errors say what is missing and what to do."""
    check_revision(revision)
    where = f"{repo_id}@{revision or 'main'}/{filename}"
    try:
        path = hf_hub_download(
            repo_id,
            filename,
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            local_files_only=local_files_only,
            token=token,
            library_name="occworlds",
            library_version=__version__,
        )
    except LocalEntryNotFoundError as error:  # offline (HF_HUB_OFFLINE=1, local_files_only or no network)
        raise CheckpointError(
            f"{where} is not in the Hugging Face cache and the Hub cannot be reached. On a machine with a "
            f"network run `{shell_command('hf', 'download', repo_id, filename, '--revision', revision or 'main')}` "
            "(or `occworlds zoo download NAME`) and copy its cache folder (~/.cache/huggingface/hub) here, or "
            "point HF_HUB_CACHE at a cache that has it."
        ) from error
    except RevisionNotFoundError as error:
        raise CheckpointError(f"{repo_id} has no revision {revision!r}; check the commit on the Hub.") from error
    except (RepositoryNotFoundError, GatedRepoError) as error:
        raise CheckpointError(
            f"The Hub repository {repo_id} does not exist or needs access (log in with `hf auth login`)."
        ) from error
    except EntryNotFoundError as error:
        raise CheckpointError(f"{where} does not exist: is it an occworlds model repository?") from error
    return Path(path)


def hub_snapshot(repo_id: str, revision: str | None, weights: Path | None = None, **download: Any) -> Path:
    """The cached snapshot folder of an occworlds repository: its weights (unless already fetched and
    verified) and its config.json. A repository of weights alone loads from their header."""
    weights = weights or hub_download(repo_id, "model.safetensors", revision=revision, **download)
    try:
        hub_download(repo_id, "config.json", revision=revision, **download)
    except CheckpointError:
        return weights
    return weights.parent


def parse_hub_name(name: str) -> tuple[str, str | None]:
    """``hf-hub:org/name[@revision]`` -> (repo id, revision or None)."""
    body = name[len(HUB_PREFIX) :]
    repo_id, _, revision = body.partition("@")
    if not REPO_ID.fullmatch(repo_id):
        raise InputError(
            f"{printable(repr(name))} is not a Hub name: write hf-hub:org/name or hf-hub:org/name@revision (org and "
            "name of letters, digits, '.', '_' and '-')."
        )
    return repo_id, check_revision(revision or None)
