"""The command line: version and listing."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import occworlds
from occworlds.cli import main


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as exit_:
        assert exit_.code == 0
    assert capsys.readouterr().out.strip() == f"occworlds {occworlds.__version__}"


def test_list_shows_every_kind_with_descriptions(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for heading in ("tokenizers", "mixers", "forecasters", "models"):
        assert f"{heading} (" in out
    assert re.search(r"vqvae2 +Multi-scale VQ-VAE-2", out)
    assert "cascadeocc-tiny" in out


def test_list_filters(capsys):
    main(["list", "cascade*"])
    out = capsys.readouterr().out
    assert "cascadeocc-plain" in out and "occworld-tiny" not in out


def test_console_script_is_installed():
    script = Path(sys.executable).parent / "occworlds"
    result = subprocess.run([str(script), "list", "vqvae*"], capture_output=True, text=True)
    assert result.returncode == 0 and "vqvae2" in result.stdout
