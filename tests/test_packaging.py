"""What a wheel installs: the package alone at the top, the zoo and the recipes inside it, and the
README's training command working from an empty folder."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_lists_every_package():
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    on_disk = {
        ".".join(path.parent.relative_to(ROOT).parts) for path in (ROOT / "occworlds").rglob("__init__.py")
    } | set(setuptools["package-dir"])
    assert set(setuptools["packages"]) == on_disk


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    command = [
        sys.executable,
        "-m",
        "pip",
        "wheel",
        "--no-deps",
        "--no-build-isolation",
        "-q",
        "-w",
        str(out),
        str(ROOT),
    ]
    subprocess.run(command, check=True, capture_output=True, timeout=300)
    return next(out.glob("occworlds-*.whl"))


@pytest.mark.slow
def test_the_wheel_installs_occworlds_alone_with_its_zoo_and_recipes(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert {name.split("/")[0] for name in names} == {"occworlds", wheel.name.split("-py")[0] + ".dist-info"}
    for inside in (
        "occworlds/model_zoo/catalogue.json",
        "occworlds/model_zoo/weights/cascadeocc-tiny.synthetic/model.safetensors",
        "occworlds/recipes/synthetic-v1/tokenizer.yaml",
        "occworlds/model_card.md",
        "occworlds/viz/web/viewer.html",
        "occworlds/viz/web/viewer.js",
        "occworlds/viz/web/three.bundle.js",
        "occworlds/viz/web/three.LICENSE",  # vendored code travels with its licence
    ):
        assert inside in names, inside
    assert not any(
        name.startswith("occworlds/model_zoo/") and name.endswith(".py") and "__init__" not in name for name in names
    )  # the zoo is data: the bundling script stays in benchmarks/
    assert not any("node_modules" in name or name.endswith(("package.json", "three-entry.js")) for name in names)


@pytest.mark.slow
def test_the_installed_wheel_trains_from_an_empty_folder(wheel, tmp_path):
    site = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)]
    subprocess.run(pip, check=True, capture_output=True, timeout=300)
    work = tmp_path / "empty"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "OCCWORLDS_DISABLE_PLUGIN_AUTOLOAD": "1"}

    def occworlds(*args: str) -> str:
        done = subprocess.run(
            [sys.executable, "-m", "occworlds", *args], cwd=work, env=env, capture_output=True, text=True, timeout=600
        )
        assert done.returncode == 0, done.stderr
        return done.stdout

    where = occworlds("recipes", "list")
    assert "synthetic-v1/tokenizer" in where
    occworlds(
        "data",
        "synth",
        "--scenes",
        "2",
        "--frames",
        "12",
        "--grid",
        "64",
        "64",
        "8",
        "--out",
        "data/synthetic-v1/train",
    )
    summary = occworlds(
        "train",
        "tokenizer",
        "--config",
        "synthetic-v1/tokenizer",
        "--max-steps",
        "2",
        "--set",
        "data.val_root=null",
        "--set",
        "batch_size=1",
    )
    assert "optimizer steps  2" in summary
    assert (work / "runs" / "synthetic-v1" / "tokenizer" / "final" / "model.safetensors").is_file()
    imported = subprocess.run(
        [sys.executable, "-c", "import occworlds.hub.zoo as z; print(z.ZOO_ROOT)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert imported.startswith(str(site))  # the installed copy, not the checkout
