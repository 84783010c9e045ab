"""The model zoo, the Hub (offline cache, fake Hub, sha256, offline miss), push_to_hub, OccWorld import."""

from __future__ import annotations

import hashlib
import json
import shlex
import time
from pathlib import Path

import huggingface_hub
import pytest
import torch
from conftest import shared_path
from fake_hub import FakeApi, FakeHub, build_cache
from huggingface_hub import ModelCard
from safetensors.torch import load_file

import occworlds
from occworlds import from_pretrained, save_pretrained
from occworlds._io import sha256_file
from occworlds.cli import main
from occworlds.config import ConfigError
from occworlds.contract import OccupancySpec
from occworlds.convert import convert_occworld, convert_occworld_vae, import_occworld, strip_prefix
from occworlds.hub import FORMAT_VERSION, CheckpointError, Zoo, ZooEntry, ZooError, default_zoo, read_checkpoint
from occworlds.hub import zoo as zoo_module

REPO = Path(__file__).resolve().parents[1]
COMMIT = "0123456789abcdef0123456789abcdef01234567"
BUNDLED = "cascadeocc-tiny.synthetic"


@pytest.fixture(scope="module")
def tokenizer() -> torch.nn.Module:
    torch.manual_seed(0)
    return occworlds.build_model("cascadeocc-tiny").tokenizer


@pytest.fixture
def hf_offline(tmp_path, monkeypatch) -> Path:
    """An empty hub cache in a temp dir, with huggingface_hub offline."""
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "home"))
    return tmp_path / "hub"


@pytest.fixture
def fake_hub(tmp_path, monkeypatch):
    with FakeHub() as hub:
        constants = huggingface_hub.constants
        monkeypatch.setattr(constants, "ENDPOINT", hub.url)
        monkeypatch.setattr(
            constants, "HUGGINGFACE_CO_URL_TEMPLATE", hub.url + "/{repo_id}/resolve/{revision}/{filename}"
        )
        monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
        monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
        monkeypatch.setenv("HF_HOME", str(tmp_path / "home"))
        yield hub


def hub_zoo(monkeypatch, tmp_path: Path, sha256: str, revision: str = COMMIT) -> Zoo:
    """The installed zoo plus one hub entry, as the default zoo."""
    entry = ZooEntry(
        name="vqvae2-tiny.test",
        architecture={"type": "vqvae2"},
        kind="tokenizer",
        status="hub",
        repo_id="occworlds/vqvae2-tiny-test",
        revision=revision,
        sha256=sha256,
        description="a test entry",
        license="apache-2.0",
        training_data="none",
    )
    zoo = Zoo([*default_zoo().entries.values(), entry], default_zoo().root)
    monkeypatch.setattr(zoo_module, "_installed", zoo)
    return zoo


def saved_bytes(model: torch.nn.Module, tmp_path: Path) -> bytes:
    return (save_pretrained(model, tmp_path / "saved") / "model.safetensors").read_bytes()


# ---- the installed catalogue ---------------------------------------------------------------------
def test_the_bundled_model_loads_offline_and_matches_its_catalogue_entry(hf_offline):
    entry = default_zoo().entry(BUNDLED)
    assert entry.status == "bundled" and entry.default and entry.preset == "cascadeocc-tiny"
    path = default_zoo().locate(BUNDLED)
    assert sha256_file(path) == entry.sha256 and path.stat().st_size == entry.size_bytes
    assert entry.size_bytes < 6 * 2**20  # small enough to ship inside the package
    model = occworlds.from_pretrained(BUNDLED)
    assert isinstance(model, occworlds.WorldModel) and not model.training
    same = occworlds.build_model("cascadeocc-tiny", pretrained=True)
    assert all(torch.equal(v, same.state_dict()[k]) for k, v in model.state_dict().items())
    info = read_checkpoint(path.parent)
    assert info.card["training"]["steps"] > 0 and entry.metrics and entry.metrics_command
    assert info.format_version == FORMAT_VERSION and OccupancySpec.from_dict(entry.occupancy) == info.occupancy
    assert info.occupancy.ground_layer == 0 and model.occupancy == info.occupancy
    card = ModelCard.load(path.parent / "README.md")
    assert card.data.datasets == ["synthetic-v1"] and card.data.eval_results
    assert f'occworlds.from_pretrained("{BUNDLED}")' in card.text
    assert set(entry.recipe) == {"recipes/synthetic-v1/tokenizer.yaml", "recipes/synthetic-v1/world-model.yaml"}
    assert all((REPO / r).is_file() for r in entry.recipe)


def test_the_zoo_documentation_lists_every_entry():
    text = (REPO / "docs" / "model-zoo.md").read_text()
    for name in default_zoo().names():
        assert f"`{name}`" in text, f"docs/model-zoo.md does not list {name}"


def test_zoo_cli_lists_describes_and_locates(capsys, hf_offline):
    assert main(["zoo", "list"]) == 0
    out = capsys.readouterr().out
    assert BUNDLED in out and "bundled in the package" in out and "64 x 64 x 8 x 0.4 m" in out
    assert main(["zoo", "info", BUNDLED, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["sha256"] == default_zoo().entry(BUNDLED).sha256
    assert main(["zoo", "download", BUNDLED]) == 0
    assert "sha256 verified" in capsys.readouterr().out
    assert main(["zoo", "info", "cascadeocc-tiny.synthetik"]) == 2
    assert "did you mean" in capsys.readouterr().err.lower()


def test_no_pretrained_weights_is_said_plainly():
    with pytest.raises(ZooError, match="No pretrained weights exist for 'cascadeocc' yet"):
        occworlds.build_model("cascadeocc", pretrained=True)
    external = [e for e in default_zoo().entries.values() if e.status == "external"]
    assert external, "the catalogue lists OccWorld's released weights as external"
    with pytest.raises(ZooError, match="occworlds convert occworld"):
        default_zoo().locate(external[0].name)
    with pytest.raises(ZooError, match=r"hosts no weights for 'occworld'; occworld.nuscenes is published elsewhere"):
        occworlds.build_model("occworld", pretrained=True)  # names the entry and its import command
    with pytest.raises(FileNotFoundError, match="No such file or folder: no-such-model. Nor is it a zoo name"):
        from_pretrained("no-such-model")


def test_a_hub_entry_must_pin_a_full_commit_and_carry_a_sha256():
    fields = dict(name="x.y", architecture="cascadeocc", status="hub", repo_id="a/b", sha256="0" * 64)
    fields.update(description="", license="", training_data="")
    with pytest.raises(ConfigError, match="not a full 40-hex commit"):
        ZooEntry(**{**fields, "revision": "main"})
    with pytest.raises(ConfigError, match="needs `repo_id` and `sha256`"):
        ZooEntry(**{**fields, "revision": COMMIT, "sha256": None})


# ---- the Hub -------------------------------------------------------------------------------------
def test_offline_cache_serves_a_pinned_zoo_entry_and_a_repo_id(tmp_path, monkeypatch, hf_offline, tokenizer):
    data = saved_bytes(tokenizer, tmp_path)
    build_cache(hf_offline, "occworlds/vqvae2-tiny-test", COMMIT, {"model.safetensors": data})
    hub_zoo(monkeypatch, tmp_path, sha256=hashlib.sha256(data).hexdigest())
    loaded = from_pretrained("vqvae2-tiny.test")
    assert all(torch.equal(v, tokenizer.state_dict()[k]) for k, v in loaded.state_dict().items())
    by_repo = from_pretrained(f"hf-hub:occworlds/vqvae2-tiny-test@{COMMIT}")
    assert by_repo.config == tokenizer.config
    assert from_pretrained("hf-hub:occworlds/vqvae2-tiny-test", revision=COMMIT).config == tokenizer.config


def test_offline_and_not_cached_fails_fast_with_what_to_download(tmp_path, monkeypatch, hf_offline):
    hub_zoo(monkeypatch, tmp_path, sha256="0" * 64)
    start = time.monotonic()
    with pytest.raises(
        CheckpointError, match=r"not in the Hugging Face cache .*hf download occworlds/vqvae2-tiny-test"
    ):
        from_pretrained("vqvae2-tiny.test")
    assert time.monotonic() - start < 5  # no retries against an unreachable Hub


def test_fake_hub_download_is_pinned_verified_and_cached(tmp_path, monkeypatch, fake_hub, tokenizer):
    data = saved_bytes(tokenizer, tmp_path)
    fake_hub.files[("occworlds/vqvae2-tiny-test", COMMIT, "model.safetensors")] = data
    config = (tmp_path / "saved" / "config.json").read_bytes()
    fake_hub.files[("occworlds/vqvae2-tiny-test", COMMIT, "config.json")] = config
    zoo = hub_zoo(monkeypatch, tmp_path, sha256=hashlib.sha256(data).hexdigest())
    assert main(["zoo", "download", "vqvae2-tiny.test"]) == 0
    assert any(method == "GET" for method, _ in fake_hub.requests)
    before = len(fake_hub.requests)
    loaded = from_pretrained("vqvae2-tiny.test")  # pinned to a commit and cached: no request at all
    assert len(fake_hub.requests) == before
    assert loaded.config == tokenizer.config
    assert not list(Path(huggingface_hub.constants.HF_HUB_CACHE).rglob("*.incomplete"))
    assert zoo.locate("vqvae2-tiny.test").read_bytes() == data


def test_fake_hub_sha256_mismatch_is_an_error_and_evicts_the_bad_copy(tmp_path, monkeypatch, fake_hub, tokenizer):
    data = saved_bytes(tokenizer, tmp_path)
    fake_hub.files[("occworlds/vqvae2-tiny-test", COMMIT, "model.safetensors")] = data
    hub_zoo(monkeypatch, tmp_path, sha256="f" * 64)
    with pytest.raises(ZooError, match="the catalogue expects f{64}"):
        from_pretrained("vqvae2-tiny.test")
    cache = Path(huggingface_hub.constants.HF_HUB_CACHE)
    assert not list(cache.glob("models--*/blobs/*")) and not list(cache.glob("models--*/snapshots/*/*"))
    gets = sum(method == "GET" for method, _ in fake_hub.requests)
    with pytest.raises(ZooError):
        from_pretrained("vqvae2-tiny.test")
    assert sum(method == "GET" for method, _ in fake_hub.requests) == gets + 1  # downloaded again


def test_eviction_never_follows_a_link_out_of_the_cache(tmp_path, monkeypatch, hf_offline, tokenizer):
    data = saved_bytes(tokenizer, tmp_path)
    build_cache(hf_offline, "occworlds/vqvae2-tiny-test", COMMIT, {"model.safetensors": data})
    hub_zoo(monkeypatch, tmp_path, sha256="f" * 64)
    outside = tmp_path / "shared" / "precious.safetensors"  # e.g. a file of a shared HF_HUB_CACHE
    outside.parent.mkdir()
    outside.write_bytes(data)
    link = next(hf_offline.glob("models--*/snapshots/*/model.safetensors"))
    link.unlink()
    link.symlink_to(outside)
    with pytest.raises(ZooError, match="the catalogue expects f{64}"):
        from_pretrained("vqvae2-tiny.test")
    assert not link.exists() and outside.read_bytes() == data  # the link dropped, its target untouched


def test_fake_hub_missing_file_and_repo_are_named(fake_hub, tokenizer, tmp_path):
    fake_hub.files[("occworlds/other", COMMIT, "config.json")] = b"{}"
    with pytest.raises(CheckpointError, match="model.safetensors does not exist"):
        from_pretrained(f"hf-hub:occworlds/other@{COMMIT}")
    with pytest.raises(CheckpointError, match="does not exist or needs access"):
        from_pretrained(f"hf-hub:occworlds/nothing-here@{COMMIT}")


def test_a_hub_load_fetches_config_json_with_the_weights_and_checks_them_together(fake_hub, tokenizer, tmp_path):
    folder = save_pretrained(tokenizer, tmp_path / "saved")
    for name in ("model.safetensors", "config.json"):
        fake_hub.files[("occworlds/tok", COMMIT, name)] = (folder / name).read_bytes()
    loaded = occworlds.tokenizers.Tokenizer.from_pretrained(f"hf-hub:occworlds/tok@{COMMIT}")
    assert loaded.config == tokenizer.config
    assert {path.split("?")[0].rsplit("/", 1)[-1] for _, path in fake_hub.requests} == {
        "model.safetensors",
        "config.json",
    }
    edited = json.loads((folder / "config.json").read_text())
    fake_hub.files[("occworlds/tok2", COMMIT, "model.safetensors")] = (folder / "model.safetensors").read_bytes()
    fake_hub.files[("occworlds/tok2", COMMIT, "config.json")] = json.dumps({**edited, "vq_weight": 5.0}).encode()
    with pytest.raises(CheckpointError, match="describe different models"):
        from_pretrained(f"hf-hub:occworlds/tok2@{COMMIT}")


def test_push_to_hub_uploads_the_saved_folder_and_returns_the_commit(monkeypatch, tokenizer):
    monkeypatch.setattr(occworlds.hub.mixin, "HfApi", FakeApi)
    FakeApi.reset()
    commit = tokenizer.push_to_hub("me/my-tokenizer", private=True, card={"name": "mine"})
    assert commit == "c" * 40
    assert FakeApi.created == [{"repo_id": "me/my-tokenizer", "private": True, "exist_ok": True}]
    (upload,) = FakeApi.uploads
    assert sorted(upload["files"]) == ["README.md", "card.json", "config.json", "model.safetensors"]
    assert json.loads(upload["files"]["card.json"]) == {"name": "mine"}
    assert 'occworlds.from_pretrained("hf-hub:me/my-tokenizer")' in upload["files"]["README.md"].decode()
    assert upload["revision"] is None and upload["create_pr"] is False and upload["ignore_patterns"] is None


def test_push_to_hub_keeps_the_hubs_readme_unless_asked_and_takes_a_branch_or_a_pr(monkeypatch, tokenizer):
    monkeypatch.setattr(occworlds.hub.mixin, "HfApi", FakeApi)
    FakeApi.reset(existing={("me/tok", "dev", "README.md")})
    tokenizer.push_to_hub("me/tok", revision="dev", create_pr=True)
    tokenizer.push_to_hub("me/tok", revision="dev", overwrite_card=True)
    kept, replaced = FakeApi.uploads
    assert kept["ignore_patterns"] == ["README.md"] and kept["revision"] == "dev" and kept["create_pr"] is True
    assert replaced["ignore_patterns"] is None


# ---- save / load of every preset -----------------------------------------------------------------
@pytest.mark.parametrize(
    "preset", ["occworld-tiny", "occworld-timemixer-tiny", "cascadeocc-plain-tiny", "cascadeocc-tiny"]
)
def test_every_preset_roundtrips_with_identical_outputs(preset, tmp_path):
    torch.manual_seed(0)
    model = occworlds.build_model(preset, tokenizer={"grid_size": [32, 32, 8]}).eval()
    loaded = occworlds.from_pretrained(model.save_pretrained(tmp_path / preset))
    occ = torch.randint(0, 18, (1, 3, 32, 32, 8))
    poses, commands = torch.zeros(1, 3, 2), torch.eye(3)[[2, 2, 2, 2]][None]
    with torch.no_grad():
        a, b = model.forecast(occ, poses, commands, 1), loaded.forecast(occ, poses, commands, 1)
    assert torch.equal(a.occupancy, b.occupancy) and torch.equal(a.poses, b.poses)
    half = from_pretrained(save_pretrained(model, tmp_path / "half", dtype=torch.float16))
    assert all(p.dtype == torch.float32 for p in half.parameters())  # stored small, loaded as the model's dtype
    assert (tmp_path / "half" / "model.safetensors").stat().st_size < 0.6 * (
        tmp_path / preset / "model.safetensors"
    ).stat().st_size


# ---- OccWorld's released weights -----------------------------------------------------------------
def official_checkpoint(path: Path, state: dict[str, torch.Tensor]) -> Path:
    """A file laid out as OccWorld's train.py saves it."""
    optimizer = {"state": {}, "param_groups": [{"lr": 1e-6, "weight_decay": 0.01, "params": [0, 1]}]}
    checkpoint = {"state_dict": state, "optimizer": optimizer, "scheduler": {"t_initial": 100}}
    torch.save({**checkpoint, "epoch": 200, "global_iter": 12345}, path)
    return path


def official_world_model_state() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    state = {}
    for line in shared_path("reference", "state_dict_keys_wm.txt").read_text().splitlines():
        key, shape, _ = line.split("\t")
        state[key] = torch.randn(*[int(s) for s in shape.split("x")], generator=g) * 0.02
    return state


@pytest.mark.slow
def test_convert_occworld_training_checkpoint_to_the_occworld_preset(tmp_path, capsys):
    state = official_world_model_state()
    path = official_checkpoint(tmp_path / "latest.pth", state)
    assert main(["convert", "occworld", str(path), str(tmp_path / "occworld")]) == 0
    assert "from_pretrained" in capsys.readouterr().out
    model = from_pretrained(tmp_path / "occworld")
    assert model.name == "occworld"
    expected = convert_occworld(state)
    assert all(torch.equal(model.state_dict()[k], v) for k, v in expected.items())
    card = read_checkpoint(tmp_path / "occworld").card
    assert sha256_file(path) in card["training"]["source"]
    hub_card = ModelCard.load(tmp_path / "occworld" / "README.md")  # the licence's colon once broke it
    assert hub_card.data.license == "other" and "OccWorld's terms" in hub_card.text
    # A bare DDP state dict works as well.
    torch.save({f"module.{k}": v for k, v in state.items()}, tmp_path / "bare.pth")
    import_occworld(tmp_path / "bare.pth", tmp_path / "bare")
    assert from_pretrained(tmp_path / "bare").config == model.config


@pytest.mark.usefixtures("parity_threads")
def test_convert_occworld_vae_keeps_official_parity(tmp_path):
    fixture = load_file(shared_path("fixtures", "occworld_vae_parity.safetensors"))
    vae = strip_prefix(fixture, "weights.")
    official_checkpoint(tmp_path / "vae.pth", {f"vae.{k}": v for k, v in vae.items()})
    tokenizer = from_pretrained(import_occworld(tmp_path / "vae.pth", tmp_path / "vqvae"))
    assert tokenizer.config["type"] == "vqvae"
    assert all(torch.equal(tokenizer.state_dict()[k], v) for k, v in convert_occworld_vae(vae).items())
    with torch.no_grad():
        tokens = tokenizer.encode(fixture["input.semantics"])[0][0]
    decisive = fixture["output.token_gap"] > 1e-5
    assert torch.equal(tokens[decisive], fixture["output.token_ids"][decisive])


def test_convert_advice_quotes_the_file_name_for_the_shell(tmp_path):
    path = tmp_path / "x'; touch pwned; echo '.pth"  # a crafted name: pasted unquoted, it would run
    torch.save({"state_dict": {"a": torch.zeros(1)}, "extra": NotATensor()}, path)
    with pytest.raises(CheckpointError) as caught:
        import_occworld(path, tmp_path / "out")
    command = next(line for line in str(caught.value).splitlines() if line.strip().startswith("python -c"))
    words = shlex.split(command)
    assert words[:2] == ["python", "-c"] and words[-1] == str(path) and len(words) == 4
    assert "sys.argv[1]" in words[2] and str(path) not in words[2]


class NotATensor:  # a class torch.load(weights_only=True) must refuse
    pass


def test_convert_refuses_pickled_objects_and_names_truncated_files(tmp_path):
    torch.save({"state_dict": {"a": torch.zeros(1)}, "extra": NotATensor()}, tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match=r"(?s)weights_only=True\) refuses .* state_dict.pth"):
        import_occworld(tmp_path / "evil.pth", tmp_path / "out")
    good = official_checkpoint(tmp_path / "ok.pth", {"vae.x": torch.zeros(3)})
    (tmp_path / "cut.pth").write_bytes(good.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        import_occworld(tmp_path / "cut.pth", tmp_path / "out")
    with pytest.raises(ValueError, match="not an OccWorld VAE state dict"):
        import_occworld(good, tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing half-written
