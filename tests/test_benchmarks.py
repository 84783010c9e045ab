"""The benchmarks' --tiny modes run and report numbers that make sense (speed itself is never asserted)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_inference_benchmark_tiny(tmp_path):
    out = tmp_path / "inference.json"
    args = ["--tiny", "--presets", "occworld", "cascadeocc", "--repeats", "1", "--json", str(out)]
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "inference.py"), *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "| occworld-tiny | bf16 |" in run.stdout and "| cascadeocc-tiny | fp32 |" in run.stdout
    report = json.loads(out.read_text())
    assert set(report["presets"]) == {"occworld-tiny", "cascadeocc-tiny"}
    for rows in report["presets"].values():
        assert [r["precision"] for r in rows] == ["fp32", "bf16"]
        flops = rows[0]["gflop"]
        assert 0 < flops["rollout"] < flops["rollout_uncached"]  # the cache saves work
        for r in rows:
            assert r["fps"] > 0 and r["peak_mb"] >= 0
            assert set(r["seconds"]) == {"encode", "rollout", "decode", "forecast", "rollout_uncached"}
        agree = rows[1]["agreement_with_fp32"]
        assert rows[0]["agreement_with_fp32"] is None and all(0 <= v <= 1 for v in agree.values())
    trained = report["trained_agreement"]["bf16"]
    assert trained["voxels_all"] > 0.9  # a trained model's decisive logits survive bf16
