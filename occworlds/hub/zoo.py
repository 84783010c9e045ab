"""The model zoo: a catalogue of pretrained checkpoints, each pinned, hashed and described.

The catalogue is data: ``model_zoo/catalogue.json`` in the repository, installed inside the package
as ``occworlds.model_zoo``. An entry's weights are either **bundled** (a folder inside the package, so
they work offline on a fresh machine), on the **hub** (a Hugging Face repo pinned to a full 40-hex
commit), or **external** (published elsewhere in another format: the entry says where and which
``occworlds convert`` command imports them). Every bundled or hub file is checked against the
catalogue's sha256 before it is loaded.

Names follow timm's ``architecture.tag``: ``cascadeocc-tiny.synthetic`` is the ``cascadeocc-tiny``
architecture trained on the synthetic world; ``build_model("cascadeocc-tiny.synthetic")`` builds it
with those weights, and ``build_model("cascadeocc-tiny", pretrained=True)`` loads the entry marked as
that architecture's default. The dot is the zoo's alone: plugin namespaces use a colon (``fsq:fsq``).
"""

from __future__ import annotations

import fnmatch
import importlib.resources
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .._io import sha256_file
from .._utils import did_you_mean
from ..config import Config, ConfigError
from ..errors import InputError
from .download import hub_download, hub_snapshot

__all__ = ["ZOO_ROOT", "Zoo", "ZooEntry", "ZooError", "default_zoo"]

# The repository's model_zoo/ folder, installed as occworlds.model_zoo (pyproject.toml: package-dir).
ZOO_ROOT = Path(str(importlib.resources.files("occworlds.model_zoo")))
CATALOGUE_FORMAT = "occworlds-zoo"
COMMIT = re.compile(r"^[0-9a-f]{40}$")


class ZooError(InputError):
    """A zoo name that does not exist, weights that are not hosted, or a catalogue that is wrong."""


@dataclass(kw_only=True)
class ZooEntry(Config):
    """One catalogue entry: a name, the architecture, where the weights are and how they were made and measured."""

    name: str  # "<architecture>.<tag>"
    architecture: str | dict  # a model preset, or a full model or tokenizer config
    kind: Literal["model", "tokenizer"] = "model"
    status: Literal["bundled", "hub", "external"]
    description: str
    license: str
    training_data: str
    path: str | None = None  # bundled: the saved folder, relative to model_zoo/
    repo_id: str | None = None  # hub: the repository
    revision: str | None = None  # hub: a full 40-hex commit, never a branch
    filename: str = "model.safetensors"  # hub: the weights file (config.json is read next to it)
    sha256: str | None = None  # of the weights file
    size_bytes: int | None = None
    url: str | None = None  # external: where the original weights are published
    convert: str | None = None  # external: the command that imports them
    default: bool = False  # what build_model(architecture, pretrained=True) loads
    recipe: tuple[str, ...] = ()  # the committed recipes that trained it
    metrics: dict = field(default_factory=dict)  # as measured by `metrics_command`
    metrics_command: str | None = None
    occupancy: dict | None = None  # the OccupancySpec the weights expect, as their checkpoint records it

    def __post_init__(self) -> None:
        where = f"zoo entry {self.name!r}"
        if self.status == "bundled" and not (self.path and self.sha256):
            raise ConfigError(f"{where}: a bundled entry needs `path` and `sha256`.")
        if self.status == "hub":
            if not (self.repo_id and self.sha256):
                raise ConfigError(f"{where}: a hub entry needs `repo_id` and `sha256`.")
            if not (self.revision and COMMIT.match(self.revision)):
                raise ConfigError(
                    f"{where}: revision {self.revision!r} is not a full 40-hex commit. Pin the commit "
                    "(a branch or tag can move under the users' feet): see `git ls-remote` or the Hub's history."
                )
        if self.status == "external" and not (self.url and self.convert):
            raise ConfigError(f"{where}: an external entry needs the `url` of the weights and the `convert` command.")

    @property
    def preset(self) -> str | None:
        """The registered preset this entry's architecture names, if any."""
        if isinstance(self.architecture, str):
            return self.architecture
        return self.architecture.get("type")

    @property
    def grid(self) -> str:
        """The voxel grid the weights expect, in a few words."""
        if not self.occupancy:
            return "-"
        spec = self.occupancy
        return f"{' x '.join(map(str, spec['grid_size']))} x {spec['voxel_size']} m"

    @property
    def where(self) -> str:
        """Where the weights are, in a few words."""
        if self.status == "bundled":
            return "bundled in the package"
        if self.status == "hub":
            return f"hf.co/{self.repo_id}@{self.revision[:7]}"
        return f"not hosted: {self.convert}"


class Zoo:
    """A catalogue of :class:`ZooEntry`, read from a ``catalogue.json`` whose folder holds bundled weights."""

    def __init__(self, entries: list[ZooEntry], root: Path) -> None:
        self.root = root
        self.entries = {e.name: e for e in entries}
        if len(self.entries) != len(entries):
            raise ZooError(f"{root / 'catalogue.json'} lists a name twice.")

    @classmethod
    def load(cls, catalogue: str | Path) -> Zoo:
        catalogue = Path(catalogue)
        try:
            data = json.loads(catalogue.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ZooError(f"The zoo catalogue {catalogue} cannot be read ({error}); reinstall occworlds.") from error
        if data.get("format") != CATALOGUE_FORMAT:
            raise ZooError(f"{catalogue} is not an occworlds zoo catalogue (format {data.get('format')!r}).")
        entries = [ZooEntry.from_dict(e, owner=f"{catalogue.name}[{i}]") for i, e in enumerate(data["entries"])]
        return cls(entries, catalogue.parent)

    def names(self) -> list[str]:
        return sorted(self.entries)

    def __contains__(self, name: object) -> bool:
        return name in self.entries

    def entry(self, name: str) -> ZooEntry:
        if name not in self.entries:
            raise ZooError(
                f"No zoo entry {name!r}.{did_you_mean(name, self.entries)} "
                f"The zoo has: {', '.join(self.names()) or 'nothing'} (occworlds zoo list)."
            )
        return self.entries[name]

    def default_for(self, preset: str) -> ZooEntry:
        """The entry ``build_model(preset, pretrained=True)`` loads."""
        if preset in self.entries:
            return self.entries[preset]
        for entry in self.entries.values():
            if entry.default and entry.preset == preset:
                return entry
        external = [e for e in self.entries.values() if e.preset == preset and e.status == "external"]
        if external:
            raise ZooError(
                f"occworlds hosts no weights for {preset!r}; "
                + "; ".join(
                    f"{e.name} is published elsewhere: download it from {e.url}, then `{e.convert}`" for e in external
                )
                + ", and load that folder with from_pretrained."
            )
        available = [f"{e.name} ({e.where})" for e in self.entries.values() if e.status != "external"]
        raise ZooError(
            f"No pretrained weights exist for {preset!r} yet. The zoo has: {', '.join(available) or 'nothing'}. "
            "Train your own with the recipes (docs/training.md)."
        )

    def locate(self, name: str, *, cache_dir: str | Path | None = None, force_download: bool = False) -> Path:
        """The local weights file of an entry, downloaded (pinned, verified) if it is on the hub."""
        entry = self.entry(name)
        if entry.status == "external":
            raise ZooError(
                f"{name} is not hosted by occworlds (licence: {entry.license}). Download it from {entry.url}, "
                f"import it with `{entry.convert}`, then load that folder with from_pretrained."
            )
        if entry.status == "bundled":
            path = self.root / entry.path / "model.safetensors"
            if not path.is_file():
                raise ZooError(f"{name}: the bundled {path} is missing; reinstall occworlds.")
        else:
            path = hub_download(
                entry.repo_id,
                entry.filename,
                revision=entry.revision,
                cache_dir=cache_dir,
                force_download=force_download,
            )
        actual = sha256_file(path)
        if actual != entry.sha256:
            if entry.status == "hub":  # drop the cached copy so that a retry downloads it again
                _evict(path)
            raise ZooError(
                f"{name}: {path} has sha256 {actual}, the catalogue expects {entry.sha256}. The file is corrupt "
                "or was replaced; it was removed from the cache, so a retry downloads it again. If it fails "
                "again, report it: the catalogue and the hosted file disagree."
                if entry.status == "hub"
                else f"{name}: {path} has sha256 {actual}, the catalogue expects {entry.sha256}. "
                "The installed package is corrupt; reinstall occworlds."
            )
        return path

    def resolve(
        self,
        name: str,
        *,
        cache_dir: str | Path | None = None,
        force_download: bool = False,
        local_files_only: bool = False,
        token: str | bool | None = None,
    ) -> Path:
        """The local folder of an entry (its verified weights and, for a hub entry, its config.json)."""
        entry = self.entry(name)
        weights = self.locate(name, cache_dir=cache_dir, force_download=force_download)
        if entry.status == "bundled":
            return weights.parent
        download = {"cache_dir": cache_dir, "force_download": force_download, "local_files_only": local_files_only}
        return hub_snapshot(entry.repo_id, entry.revision, weights, token=token, **download)

    def loadable(self, pattern: str = "*", kind: str = "model") -> list[str]:
        """The names of hosted entries of `kind` whose name or architecture matches the shell-style `pattern`."""
        return sorted(
            entry.name
            for entry in self.entries.values()
            if entry.kind == kind
            and entry.status != "external"
            and (fnmatch.fnmatchcase(entry.name, pattern) or fnmatch.fnmatchcase(entry.preset or "", pattern))
        )

    def describe(self, name: str) -> dict[str, Any]:
        """Everything the catalogue says of an entry, as data."""
        return self.entry(name).to_dict()


def _evict(path: Path) -> None:
    """Remove a cached download: its snapshot link, and the blob it points to only where that blob lies
    in the same repository's ``blobs/`` (a link out of the cache, to a shared or crafted place, is
    unlinked and never followed)."""
    blob, blobs = path.resolve(), (path.parents[2] / "blobs").resolve()  # snapshots/<rev>/<file> -> blobs/
    path.unlink(missing_ok=True)
    if blob.is_relative_to(blobs):
        blob.unlink(missing_ok=True)


_installed: Zoo | None = None  # read on first use; a test may put another catalogue here


def default_zoo() -> Zoo:
    """The catalogue installed with occworlds."""
    global _installed
    if _installed is None:
        _installed = Zoo.load(ZOO_ROOT / "catalogue.json")
    return _installed
