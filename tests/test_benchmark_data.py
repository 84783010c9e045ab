import dataclasses
import json

import pytest

from occworlds.cli import main
from occworlds.data import BENCHMARKS, BenchmarkError, OccupancyWindows, get_benchmark

SMALL = {"train_scenes": 2, "val_scenes": 1, "frames": 12}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    benchmark = get_benchmark("synthetic-v1").resized(**SMALL)
    return benchmark, benchmark.generate(tmp_path_factory.mktemp("bench") / "synthetic-v1", progress=False)


def test_the_benchmark_has_disjoint_splits_and_is_deterministic(small, tmp_path):
    benchmark, root = small
    assert benchmark.fingerprint is None and BENCHMARKS["synthetic-v1"].fingerprint  # only the real size is pinned
    train, val = (OccupancyWindows(root / split, 11, mode="sequential").index for split in ("train", "val"))
    assert [s.name for s in train.scenes] == ["synth-0000", "synth-0001"]
    assert [s.name for s in val.scenes] == ["synth-0100"]
    assert train.grid_size == (64, 64, 8) and len(val.scenes[0]) == 12
    first = json.loads((root / "benchmark.json").read_text())["fingerprint"]
    again = benchmark.generate(tmp_path / "again", progress=False)
    assert json.loads((again / "benchmark.json").read_text())["fingerprint"] == first
    assert benchmark.check(root) == root


def test_other_frames_and_other_benchmarks_are_refused(small, tmp_path):
    benchmark, root = small
    with pytest.raises(BenchmarkError, match="cannot be compared"):
        dataclasses.replace(benchmark, fingerprint="0" * 64).generate(tmp_path / "x", progress=False)
    with pytest.raises(BenchmarkError, match=r"differs in \['frames', 'train_scenes', 'val_scenes'\]"):
        get_benchmark("synthetic-v1").check(root)
    with pytest.raises(BenchmarkError, match="other frames than synthetic-v1's"):
        dataclasses.replace(benchmark, fingerprint="0" * 64).check(root)
    with pytest.raises(BenchmarkError, match="benchmark.json is missing.*occworlds data benchmark synthetic-v1"):
        benchmark.check(tmp_path)
    with pytest.raises(BenchmarkError, match="Did you mean .synthetic-v1."):
        get_benchmark("synthetic-v2")


def test_cli_names_an_unknown_benchmark(capsys):
    assert main(["data", "benchmark", "synthetic-v0", "--out", "unused"]) == 2
    assert "Unknown benchmark 'synthetic-v0'" in capsys.readouterr().err
