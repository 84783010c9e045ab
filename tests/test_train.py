"""The training engine: both stages from the CLI, exact resume, signals, corrupt checkpoints, torchrun DDP."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import needs_diffusers
from huggingface_hub import ModelCard

from occworlds import from_pretrained, save_pretrained
from occworlds.cli import main
from occworlds.config import ConfigError
from occworlds.data import SynthConfig, data_occupancy, synthesize
from occworlds.hub import read_checkpoint
from occworlds.layers import Checkpointable
from occworlds.models import build_model
from occworlds.train import (
    EpochSampler,
    OptimConfig,
    TrainConfig,
    Trainer,
    TrainingError,
    apply_overrides,
    engine,
    latest_checkpoint,
    load_recipe,
)
from occworlds.train.logs import read_log

GRID = [32, 32, 8]
MODEL = {"type": "cascadeocc-tiny", "tokenizer": {"grid_size": GRID}}
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Three 16-frame synthetic scenes on a 32 x 32 x 8 grid."""
    folder = tmp_path_factory.mktemp("synth32")
    synthesize(folder, 3, seed=0, config=SynthConfig(grid_size=tuple(GRID), frames=16), progress=False)
    return folder


def recipe(data: Path, out: Path, stage: str = "tokenizer", **fields) -> dict:
    """A few-second recipe: 6 windows per epoch (3 scenes x 2 draws)."""
    base = {
        "stage": stage,
        "model": MODEL,
        "data": {"root": str(data), "window": 4 if stage == "tokenizer" else 6, "draws_per_scene": 2},
        "optim": {"lr": 2e-3, "warmup_steps": 2, "min_lr": 1e-5},
        "epochs": 4,
        "batch_size": 2 if stage == "tokenizer" else 1,
        "log_every": 1,
        "checkpoint_every": 1000,
        "out": str(out),
    }
    return apply_overrides(base, [f"{k}={json.dumps(v)}" for k, v in fields.items()])


def trainer(data: Path, out: Path, stage: str = "tokenizer", *, tokenizer=None, resume=False, **fields) -> Trainer:
    config = TrainConfig.from_dict(recipe(data, out, stage, **fields))
    return Trainer(config, tokenizer=tokenizer, resume=resume, device="cpu", progress=False)


def metrics(out: Path, kind: str = "train") -> list[dict]:
    """The `kind` records of a run's metrics.jsonl, each as its step, epoch and values in one dict."""
    return [{"step": r.step, "epoch": r.epoch, **r.values} for r in read_log(out) if r.kind == kind]


@pytest.fixture(scope="module")
def tokenizer_run(data, tmp_path_factory) -> Path:
    """A tokenizer trained for 12 steps, exported to <out>/final."""
    out = tmp_path_factory.mktemp("tok")
    trainer(data, out, max_steps=12).fit()
    return out


# ---- recipes -------------------------------------------------------------------------------------
def test_overrides_refine_a_preset_and_parse_yaml_scalars():
    out = apply_overrides(
        {"model": "cascadeocc-tiny", "optim": {"lr": 1e-3}},
        ["model.tokenizer.grid_size=[32, 32, 8]", "optim.lr=5e-4", "ema_decay=null"],
    )
    assert out["model"] == {"type": "cascadeocc-tiny", "tokenizer": {"grid_size": [32, 32, 8]}}
    assert out["ema_decay"] is None
    assert OptimConfig.from_dict(out["optim"]).lr == 5e-4  # YAML 1.1 reads 5e-4 as a string; configs take it
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides({}, ["optim.lr"])


@pytest.mark.parametrize("path", sorted((REPO / "recipes").glob("*/*.yaml")), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_recipe_in_the_repo_validates_and_builds(path):
    config = load_recipe(path)
    assert config.stage == path.stem
    build_model(config.model)  # the model a recipe names exists and its overrides are valid
    if path.parent.name in ("occworld", "cascadeocc"):  # the paper's recipes carry OccWorld's hyperparameters
        assert (config.optim.lr, config.optim.weight_decay, config.optim.grad_clip) == (1e-3, 0.01, 35)
        assert config.optim.warmup_steps == (200 if config.stage == "tokenizer" else 50)
        assert config.data.window == (10 if config.stage == "tokenizer" else 16)


def test_a_recipe_field_that_does_not_exist_is_an_error(tmp_path, data):
    with pytest.raises(ConfigError, match="epoch"):
        TrainConfig.from_dict(recipe(data, tmp_path, epoch=3))


# ---- the sampler ---------------------------------------------------------------------------------
def test_sampler_splits_the_global_batches_of_one_process_between_ranks_and_resumes_mid_epoch():
    single = EpochSampler(10, 4, seed=3)
    single.set_epoch(2)
    ranks = [EpochSampler(10, 2, seed=3, rank=r, world_size=2) for r in range(2)]
    for r in ranks:
        r.set_epoch(2)
    merged = [i for pair in zip(*(list(r) for r in ranks)) for i in pair]  # interleave ... per batch of 2
    one = list(single)
    assert len(one) == 8  # 2 full global batches; the incomplete third is dropped
    per_rank = [list(r) for r in ranks]
    for b in range(2):
        assert one[4 * b : 4 * b + 4] == per_rank[0][2 * b : 2 * b + 2] + per_rank[1][2 * b : 2 * b + 2]
    assert sorted(merged) == sorted(one)
    single.set_epoch(2, start_batch=1)
    assert list(single) == one[4:]
    single.set_epoch(3)
    assert list(single) != one  # another epoch, another order
    with pytest.raises(ValueError, match="lower batch_size"):
        EpochSampler(3, 2, world_size=2)


# ---- the two stages, end to end ------------------------------------------------------------------
def test_tokenizer_stage_learns_and_logs_codebook_statistics(data, tmp_path):
    summary = trainer(data, tmp_path, max_steps=12).fit()
    records = metrics(tmp_path)
    assert [r["step"] for r in records] == list(range(1, 13))
    first, last = records[0], records[-1]
    assert last["loss"] < 0.8 * first["loss"], (first["loss"], last["loss"])
    assert {"recon", "lovasz", "vq", "perplexity/0", "usage/0", "lr", "grad_norm", "samples_per_s"} <= set(last)
    assert summary.steps == 12 and summary.exported == str(tmp_path / "final")
    info = read_checkpoint(tmp_path / "final")
    assert info.kind == "tokenizer" and info.card["training"]["steps"] == 12
    assert info.occupancy == data_occupancy(data)  # the data it learnt, recorded with it
    card = ModelCard.load(tmp_path / "final" / "README.md")  # a valid Hub card
    assert card.data.library_name == "occworlds" and yaml.safe_load(card.content.split("---")[1])
    assert "optimizer steps" in summary.table()


def test_the_last_step_is_validated_whatever_the_schedule_and_the_card_says_when(data, tmp_path):
    """2 epochs of 3 steps with validation every epoch: the run's end (step 6) is validated, not only
    the first epoch's (step 3), and the summary and the card name the step their figures come from."""
    summary = trainer(data, tmp_path, epochs=2, val_every=1, **{"data.val_root": str(data), "data.val_limit": 2}).fit()
    validated = metrics(tmp_path, "val")
    assert [(r["step"], r["epoch"]) for r in validated] == [(3, 1.0), (6, 2.0)]
    assert summary.validated_at == (6, 2.0) and "step 6 (epoch 2.00)" in summary.table()
    card = read_checkpoint(tmp_path / "final").card
    (result,) = card["results"]
    assert result["task"] == "occupancy-reconstruction" and result["measured_at"] == {"step": 6, "epoch": 2.0}
    assert result["metrics"]["miou"]["value"] == round(summary.validation["recon_miou"], 2)
    assert card["title"] == "vqvae2 tokenizer of cascadeocc-tiny, trained on occworlds-synthetic"
    assert card["name"] == "vqvae2.occworlds-synthetic" and card["limitations"]
    readme = (tmp_path / "final" / "README.md").read_text()
    assert "Measured at training step 6 (epoch 2.0)." in readme and "world-model world-model" not in readme


def test_world_model_stage_freezes_the_tokenizer_and_learns(data, tmp_path, tokenizer_run):
    tokenizer = from_pretrained(tokenizer_run / "final")
    run = trainer(data, tmp_path, "world-model", tokenizer=tokenizer_run / "final", max_steps=14)
    run.fit()
    records = metrics(tmp_path)
    first, last = sum(r["loss"] for r in records[:3]), sum(r["loss"] for r in records[-3:])
    assert last < 0.8 * first, (first, last)
    assert {"tokens/0", "tokens/1", "tokens/2", "pose"} <= set(records[-1])
    for name, value in tokenizer.state_dict().items():  # the tokenizer did not move
        torch.testing.assert_close(run.tokenizer.state_dict()[name], value, rtol=0, atol=0, msg=name)
    exported = from_pretrained(tmp_path / "final")
    assert type(exported).__name__ == "WorldModel"


def test_a_world_model_learns_the_datas_flow_as_a_second_target(data, tmp_path, tokenizer_run):
    fields = {"model": {**MODEL, "flow_head": True}, "data.cache": str(tmp_path / "cache")}
    run = trainer(data, tmp_path, "world-model", tokenizer=tokenizer_run / "final", max_steps=14, **fields)
    run.fit()  # the frame cache gives labels and masks, the frame files the flow
    records = metrics(tmp_path)
    first, last = sum(r["flow"] for r in records[:3]), sum(r["flow"] for r in records[-3:])
    assert last < 0.8 * first, (first, last)
    assert from_pretrained(tmp_path / "final").flow_head is not None


def test_a_world_model_fits_its_agent_forecaster_on_the_boxes_first_and_resumes_with_it(
    data, tmp_path, tokenizer_run, monkeypatch
):
    fields = {"model": {**MODEL, "agent_forecaster": True}, "agent_steps": 20, "checkpoint_every": 2}
    run = trainer(data, tmp_path, "world-model", tokenizer=tokenizer_run / "final", max_steps=2, **fields)
    fitted = {k: v.clone() for k, v in run.module.agent_forecaster.state_dict().items()}
    assert fitted["out.weight"][:18].abs().sum() > 0  # it moved from its start (the last step repeated) ...
    run.fit()
    trained = from_pretrained(tmp_path / "final").agent_forecaster
    for name, value in trained.state_dict().items():  # ... and stage 2 left it as fitted
        assert torch.equal(value, fitted[name]), name

    def refit(*args, **kwargs):
        raise AssertionError("a resumed run fitted its agent forecaster again")

    monkeypatch.setattr(engine, "fit_agent_forecaster", refit)
    fields["max_steps"] = 3
    resumed = trainer(data, tmp_path, "world-model", tokenizer=tokenizer_run / "final", resume=True, **fields)
    assert resumed.step == 2  # from the checkpoint, the fitted forecaster with it
    for name, value in resumed.module.agent_forecaster.state_dict().items():
        assert torch.equal(value, fitted[name]), name
    resumed.folder.release()
    with pytest.raises(ConfigError, match="agent_steps is a number of steps, >= 0"):
        TrainConfig.from_dict(recipe(data, tmp_path / "bad", "world-model", agent_steps=-1))


def test_a_flow_head_on_data_without_flow_is_refused_naming_the_field(data, tmp_path, tokenizer_run):
    bare = tmp_path / "bare"
    shutil.copytree(data, bare)
    index = json.loads((bare / "index.json").read_text())
    del index["grid"]["fields"]["flow"]
    (bare / "index.json").write_text(json.dumps(index))
    with pytest.raises(TrainingError, match=r"carry no \['flow'\]"):
        trainer(
            bare, tmp_path / "run", "world-model", tokenizer=tokenizer_run / "final", model={**MODEL, "flow_head": True}
        )


def test_cli_trains_both_stages_then_evaluates_and_forecasts(data, tmp_path, capsys):
    spec = json.dumps(MODEL)
    tok = tmp_path / "tok.yaml"
    tok.write_text(yaml.safe_dump(recipe(data, tmp_path / "tok", max_steps=3)))
    assert main(["train", "tokenizer", "--config", str(tok), "--device", "cpu", "--set", f"model={spec}"]) == 0
    assert "exported model" in capsys.readouterr().out
    wm = tmp_path / "wm.yaml"
    wm.write_text(yaml.safe_dump(recipe(data, tmp_path / "wm", "world-model", max_steps=3)))
    args = ["train", "world-model", "--config", str(wm), "--tokenizer", str(tmp_path / "tok" / "final")]
    assert main([*args, "--device", "cpu"]) == 0
    capsys.readouterr()

    final = str(tmp_path / "wm" / "final")
    assert main(["eval", "--checkpoint", final, "--task", "recon", "--data", str(data), "--limit", "2"]) == 0
    assert "| Method | IoU | mIoU |" in capsys.readouterr().out
    report = tmp_path / "report.json"
    args = ["eval", "--checkpoint", final, "--data", str(data), "--limit", "2", "--json", str(report)]
    assert main([*args, "--precision", "bf16", "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "mIoU 1s" in out and "L2 at t (m), UniAD" in out
    assert json.loads(report.read_text())["forecasting"]["miou"]

    assert main(["forecast", "--checkpoint", final, "--scene", str(data), "--out", str(tmp_path / "fc")]) == 0
    trajectory = json.loads((tmp_path / "fc" / "trajectory.json").read_text())
    assert len(trajectory["forecast"]) == 6 and len(trajectory["planned"]) == 6
    first = tmp_path / "fc" / trajectory["forecast"][0]["path"]
    with __import__("numpy").load(first) as npz:
        assert npz["semantics"].shape == tuple(GRID)


@needs_diffusers
def test_cli_trains_a_latent_world_model_and_scores_it_with_the_true_trajectory(data, tmp_path, capsys):
    """The latent family through the same commands: tokenizer, world model, then an evaluation in the
    GT-trajectory setting, which the report names."""
    latent = {"type": "latent-flow-tiny", "tokenizer": {"grid_size": GRID}}
    tok = tmp_path / "tok.yaml"
    vqvae = {**latent, "type": "occworld-tiny"}  # the latent row's tokenizer, trained by its own preset
    tok.write_text(yaml.safe_dump(recipe(data, tmp_path / "tok", max_steps=2, model=vqvae)))
    assert main(["train", "tokenizer", "--config", str(tok), "--device", "cpu"]) == 0
    wm = tmp_path / "wm.yaml"
    wm.write_text(yaml.safe_dump(recipe(data, tmp_path / "wm", "world-model", max_steps=2, model=latent)))
    assert main(["train", "world-model", "--config", str(wm), "--tokenizer", str(tmp_path / "tok" / "final")]) == 0
    assert "latent/0" in (tmp_path / "wm" / "metrics.jsonl").read_text()
    capsys.readouterr()
    final = str(tmp_path / "wm" / "final")
    args = ["eval", "--checkpoint", final, "--data", str(data), "--limit", "1", "--trajectory", "ground_truth"]
    assert main([*args, "--no-references"]) == 0
    assert "GT trajectory: the model was fed the true future ego steps" in capsys.readouterr().out


def test_a_world_model_takes_its_tokenizers_stage1_loss_settings(data, tmp_path):
    """Class weights are how stage 1 trained, not architecture: the world-model recipe need not repeat
    them, and the exported world model records the tokenizer's."""
    weights = [float(c + 1) for c in range(18)]
    tok = {"type": "cascadeocc-tiny", "tokenizer": {"grid_size": GRID, "class_weights": weights}}
    trainer(data, tmp_path / "tok", model=tok, max_steps=2).fit()
    run = trainer(data, tmp_path / "wm", "world-model", tokenizer=tmp_path / "tok" / "final", max_steps=2)
    assert run.tokenizer.cfg.class_weights == tuple(weights)
    run.fit()
    assert from_pretrained(tmp_path / "wm" / "final").config["tokenizer"]["class_weights"] == weights


def test_the_token_cache_gives_each_frames_tokens_alone_whatever_window_held_it_first(data, tokenizer_run):
    final = tokenizer_run / "final"
    run = trainer(data, tokenizer_run / "cache-check", "world-model", tokenizer=final, token_cache_gib=1)
    tokenizer, cache = run.module.tokenizer, run.token_cache
    scene = run.windows.index.scenes[0]
    frames = [run.windows.index.read_frame(scene, t)["semantics"] for t in range(9)]
    occ = torch.from_numpy(np.stack(frames)).long()[None]
    late = cache.quantize(occ[:, 3:9], [scene.name], torch.tensor([3]))
    assert len(cache) == 6
    calls = []
    tokenizer.quantize = lambda occ, quantize=tokenizer.quantize: calls.append(occ.shape) or quantize(occ)
    early = cache.quantize(occ[:, :6], [scene.name], torch.tensor([0]))
    assert calls == [(1, 1, *GRID)] * 3 and len(cache) == 9  # frames 3-5 came from the cache
    with torch.no_grad():
        window = tokenizer.quantize(occ[:, :6])
    for k, (cached, direct) in enumerate(zip(early, window)):
        assert torch.equal(cached.indices, direct.indices), k  # the window's own pass, up to float rounding
        torch.testing.assert_close(cached.features, direct.features, rtol=0, atol=1e-5)
        torch.testing.assert_close(cached.codes, direct.codes, rtol=0, atol=1e-5)
        assert cached.codes.stride() == direct.codes.stride()  # channels-last, as the forecaster reads fastest
        assert torch.equal(cached.features[:, 3:], late[k].features[:, :3])  # one value per frame, bit for bit
    run.folder.release()


def test_a_world_model_trained_on_cached_tokens_learns_as_one_quantizing_every_window(data, tmp_path, tokenizer_run):
    losses = {}
    for gib in (0, 1):
        run = trainer(data, tmp_path / str(gib), "world-model", tokenizer=tokenizer_run / "final", max_steps=6,
                      token_cache_gib=gib)  # fmt: skip
        run.fit()
        losses[gib] = [r["loss"] for r in metrics(tmp_path / str(gib))]
    assert len(run.token_cache) > 0
    assert losses[1] == pytest.approx(losses[0], rel=1e-4)


def test_a_run_on_cached_tokens_resumes_bit_for_bit(data, tmp_path, tokenizer_run):
    def run(out: Path, steps: int, resume: bool = False) -> Trainer:
        return trainer(data, out, "world-model", tokenizer=tokenizer_run / "final", max_steps=steps,
                       token_cache_gib=1, resume=resume)  # fmt: skip

    straight = run(tmp_path / "straight", 7)
    straight.fit()
    run(tmp_path / "split", 4).fit()
    resumed = run(tmp_path / "split", 7, resume=True)  # a new process's cache: empty again
    resumed.fit()
    _assert_same_state(straight, resumed)
    assert [r["loss"] for r in metrics(tmp_path / "split")] == [r["loss"] for r in metrics(tmp_path / "straight")]


# ---- refusals ------------------------------------------------------------------------------------
def test_a_token_cache_too_small_or_in_the_wrong_stage_is_refused_saying_what_it_needs(data, tmp_path, tokenizer_run):
    with pytest.raises(TrainingError, match=r"too small for the 48 frames .* take 0\.\d+ GiB.* or set it to 0"):
        trainer(data, tmp_path, "world-model", tokenizer=tokenizer_run / "final", token_cache_gib=1e-6)
    with pytest.raises(ConfigError, match="in the world-model stage"):
        trainer(data, tmp_path, token_cache_gib=1)


def test_world_model_refuses_a_missing_untrained_or_mismatched_tokenizer(data, tmp_path, tokenizer_run):
    with pytest.raises(TrainingError, match="needs a trained tokenizer"):
        trainer(data, tmp_path, "world-model")
    with pytest.raises(TrainingError, match="does not exist"):
        trainer(data, tmp_path, "world-model", tokenizer=tmp_path / "nowhere")
    fresh = save_pretrained(build_model(MODEL).tokenizer, tmp_path / "fresh")
    with pytest.raises(TrainingError, match="never trained"):
        trainer(data, tmp_path, "world-model", tokenizer=fresh)
    other = {"type": "cascadeocc-tiny", "tokenizer": {"grid_size": GRID, "codebook_size": 128}}
    with pytest.raises(TrainingError, match="codebook_size"):
        trainer(data, tmp_path, "world-model", tokenizer=tokenizer_run / "final", model=other)


def test_a_world_model_trains_on_a_zoo_models_tokenizer_by_name(tmp_path):
    """The bundled model is a lone weights file to the trainer (its card is not in the header): the
    catalogue vouches for its training, so its tokenizer is taken as trained."""
    grid = (64, 64, 8)  # the bundled model's grid
    synthesize(tmp_path / "data", 1, seed=0, config=SynthConfig(grid_size=grid, frames=8), progress=False)
    run = trainer(
        tmp_path / "data",
        tmp_path / "wm",
        "world-model",
        tokenizer="cascadeocc-tiny.synthetic",
        model="cascadeocc-tiny",
        max_steps=1,
    )
    bundled = from_pretrained("cascadeocc-tiny.synthetic").tokenizer.state_dict()
    assert all(torch.equal(v, bundled[k].float()) for k, v in run.tokenizer.state_dict().items())


def test_clear_errors_for_missing_data_a_grid_mismatch_and_fp16_on_cpu(data, tmp_path):
    with pytest.raises(TrainingError, match="No scene index"):
        trainer(tmp_path / "nothing", tmp_path)
    with pytest.raises(TrainingError, match=r"set model.tokenizer.grid_size=\[32, 32, 8\]"):
        trainer(data, tmp_path, model="cascadeocc-tiny")
    with pytest.raises(TrainingError, match="fp16 needs CUDA"):
        trainer(data, tmp_path, precision="fp16")


def test_cli_refuses_a_recipe_of_the_other_stage_without_a_traceback(data, tmp_path, capsys):
    path = tmp_path / "tok.yaml"
    path.write_text(yaml.safe_dump(recipe(data, tmp_path)))
    assert main(["train", "world-model", "--config", str(path), "--tokenizer", "x", "--device", "cpu"]) == 2
    assert "is a 'tokenizer' recipe" in capsys.readouterr().err
    assert main(["train", "tokenizer", "--config", str(path), "--set", "model=occworld-huge"]) == 2
    assert "occworld-huge" in capsys.readouterr().err


# ---- precision, accumulation, EMA ----------------------------------------------------------------
def test_bf16_autocast_with_accumulation_and_ema_trains_and_keeps_the_codebooks_fp32(data, tmp_path):
    run = trainer(data, tmp_path, precision="bf16", grad_accum=2, ema_decay=0.9, max_steps=2)
    summary = run.fit()
    assert summary.steps == 2 and all(r["loss"] == r["loss"] for r in metrics(tmp_path))
    assert all(p.dtype == torch.float32 for p in run.module.parameters())
    assert all(b.dtype == torch.float32 for b in run.module.buffers() if b.is_floating_point())
    assert read_checkpoint(tmp_path / "final").card["training"]["ema"] is True
    exported = from_pretrained(tmp_path / "final")  # the EMA weights, not the raw ones
    ema = run.ema.module.state_dict()
    assert all(torch.equal(v, ema[k]) for k, v in exported.state_dict().items())


def test_the_fused_optimizer_trains_to_the_same_losses_up_to_float_rounding(data, tmp_path):
    # Weights are not compared: Adam turns the rounding noise of gradients that are zero in exact
    # arithmetic (attention key biases) into steps of the learning rate's size, which the loss never sees.
    losses = {}
    for fused in (False, True):  # one after the other: each trainer seeds the global RNG that its run draws from
        run = trainer(data, tmp_path / str(fused), max_steps=4, **{"optim.fused": fused})
        assert run.optimization.optimizer.defaults["fused"] is (True if fused else None)
        run.fit()
        losses[fused] = [r["loss"] for r in metrics(tmp_path / str(fused))]
    assert len(losses[True]) == 4
    assert losses[True] == pytest.approx(losses[False], rel=1e-4)


# ---- never lose work -----------------------------------------------------------------------------
def _assert_same_state(a: Trainer, b: Trainer) -> None:
    for name, value in a.module.state_dict().items():
        assert torch.equal(value, b.module.state_dict()[name]), name
    opt_a, opt_b = a.optimization.optimizer, b.optimization.optimizer
    for pa, pb in zip(opt_a.param_groups[0]["params"], opt_b.param_groups[0]["params"]):
        sa, sb = opt_a.state.get(pa, {}), opt_b.state.get(pb, {})
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert opt_a.param_groups[0]["lr"] == opt_b.param_groups[0]["lr"]


def test_the_learning_rate_follows_occworlds_schedule_step_for_step(data, tmp_path):
    from timm.scheduler import CosineLRScheduler

    # 3 batches per epoch x 700 epochs = 2,100 steps, warmup 200 (OccWorld's tokenizer stage).
    ours = trainer(data, tmp_path, optim={"lr": 1e-3, "warmup_steps": 200, "min_lr": 1e-6}, epochs=700, ema_decay=None)
    assert ours.total_steps == 2100
    used = []
    for _ in range(ours.total_steps):
        used.append(ours.optimization.optimizer.param_groups[0]["lr"])  # what the optimizer step is about to use
        ours._optimizer_step()
    # OccWorld's train.py: optimizer.step(); scheduler.step_update(global_iter); global_iter += 1
    optimizer = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=1e-3, weight_decay=0.01)
    scheduler = CosineLRScheduler(
        optimizer, t_initial=2100, lr_min=1e-6, warmup_t=200, warmup_lr_init=1e-6, t_in_epochs=False
    )
    official = []
    for global_iter in range(2100):
        official.append(optimizer.param_groups[0]["lr"])
        scheduler.step_update(global_iter)
    for step in (0, 1, 50, 200, 1000, 2099):
        assert used[step] == official[step], step
    assert used[1] == 1e-6 and used[2] > 1e-6  # step 1 still at the warmup's start, as OccWorld's


def test_resume_is_bit_identical_to_an_uninterrupted_run(data, tmp_path):
    # 3 batches per epoch: stopping at step 4 is mid-epoch, so the sampler position matters too.
    straight = trainer(data, tmp_path / "straight", max_steps=7, ema_decay=0.9)
    straight.fit()
    trainer(data, tmp_path / "split", max_steps=4, ema_decay=0.9).fit()
    # The second half recomputes its activations: a change a resume allows, and the same numbers.
    resumed = trainer(data, tmp_path / "split", max_steps=7, ema_decay=0.9, activation_checkpointing=True, resume=True)
    assert resumed.step == 4 and resumed.epoch == 1 and resumed.position == 1
    blocks = [m for m in resumed.module.modules() if isinstance(m, Checkpointable)]
    assert blocks and all(block.checkpointing for block in blocks)
    resumed.fit()
    _assert_same_state(straight, resumed)
    ema_a, ema_b = straight.ema.module.state_dict(), resumed.ema.module.state_dict()
    assert all(torch.equal(v, ema_b[k]) for k, v in ema_a.items())
    losses = [r["loss"] for r in metrics(tmp_path / "straight")]
    assert [r["loss"] for r in metrics(tmp_path / "split")] == losses


def test_a_corrupt_newest_checkpoint_falls_back_to_the_previous_one(data, tmp_path):
    trainer(data, tmp_path, max_steps=4, checkpoint_every=2, keep_checkpoints=5).fit()
    folder = tmp_path / "checkpoints"
    assert [p.name for p in sorted(folder.glob("step-*"))] == ["step-00000002", "step-00000004"]
    newest = folder / "step-00000004" / "model.safetensors"
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # a crash mid-copy
    with pytest.warns(RuntimeWarning, match="step-00000004 is corrupt"):
        assert latest_checkpoint(folder) == folder / "step-00000002"
    with pytest.warns(RuntimeWarning):
        resumed = trainer(data, tmp_path, max_steps=4, checkpoint_every=2, resume=True)
    assert resumed.step == 2


def test_checkpoints_keep_the_newest_k_and_a_failed_save_leaves_no_trace(data, tmp_path, monkeypatch):
    run = trainer(data, tmp_path, max_steps=4, checkpoint_every=1, keep_checkpoints=2)
    run.fit()
    folder = tmp_path / "checkpoints"
    assert [p.name for p in sorted(folder.iterdir())] == ["step-00000003", "step-00000004"]

    import occworlds.train.checkpoint as checkpoint

    def disk_full(tensors, path, metadata=None):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(checkpoint, "save_safetensors", disk_full)
    run.step = 5
    with pytest.raises(OSError, match=r"No space left on device: '.*/checkpoints/step-00000005/model\.safetensors'"):
        run.save()
    assert [p.name for p in sorted(folder.iterdir())] == ["step-00000003", "step-00000004"]


def _spawn(args: list[str], **env: str) -> subprocess.Popen:
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", **env}
    return subprocess.Popen(args, env=environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_saves_a_checkpoint_and_exits_cleanly(data, tmp_path, signum):
    path = tmp_path / "tok.yaml"
    path.write_text(yaml.safe_dump(recipe(data, tmp_path / "run", epochs=200)))
    process = _spawn(
        [sys.executable, "-m", "occworlds", "train", "tokenizer", "--config", str(path), "--device", "cpu"]
    )
    log = tmp_path / "run" / "metrics.jsonl"
    deadline = time.monotonic() + 120
    while not (log.exists() and log.read_text().count("\n") >= 2):
        assert process.poll() is None and time.monotonic() < deadline, process.communicate()[0]
        time.sleep(0.2)
    process.send_signal(signum)
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 128 + signum, output  # 130 for Ctrl-C: a shell's `&&` stops there
    assert "on a signal; resume with --resume" in output
    steps = [r["step"] for r in metrics(tmp_path / "run")]
    saved = latest_checkpoint(tmp_path / "run" / "checkpoints")
    assert saved is not None and saved.name == f"step-{steps[-1]:08d}"
    assert not (tmp_path / "run" / "final").exists()  # an interrupted run is not exported as finished


# ---- torchrun ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_two_gloo_processes_match_one_process_with_the_same_global_batch(data, tmp_path, tokenizer_run):
    def run(out: Path, processes: int) -> list[dict]:
        path = tmp_path / f"{out.name}.yaml"
        path.write_text(yaml.safe_dump(recipe(data, out, "world-model", batch_size=2 // processes, max_steps=5)))
        cli = [
            "-m",
            "occworlds",
            "train",
            "world-model",
            "--config",
            str(path),
            "--tokenizer",
            str(tokenizer_run / "final"),
            "--device",
            "cpu",
        ]
        if processes == 1:
            command = [sys.executable, *cli]
        else:
            command = [
                sys.executable,
                "-m",
                "torch.distributed.run",
                "--standalone",
                f"--nproc_per_node={processes}",
                *cli,
            ]
        process = _spawn(command)
        output, _ = process.communicate(timeout=300)
        assert process.returncode == 0, output
        return metrics(out)

    single, ddp = run(tmp_path / "single", 1), run(tmp_path / "ddp", 2)
    assert [r["step"] for r in ddp] == [r["step"] for r in single] == [1, 2, 3, 4, 5]
    for a, b in zip(single, ddp):
        # The same samples and the same averaged gradients; only the order of float sums differs.
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-5), (a, b)
        assert b["grad_norm"] == pytest.approx(a["grad_norm"], rel=1e-5), (a, b)
    weights_a = from_pretrained(tmp_path / "single" / "final").state_dict()
    weights_b = from_pretrained(tmp_path / "ddp" / "final").state_dict()
    # Compared as a whole: a tensor whose gradient is zero in exact arithmetic (an attention key bias,
    # which softmax ignores) gets float noise there, and Adam turns noise into full-size steps.
    a = torch.cat([v.flatten().double() for v in weights_a.values()])
    b = torch.cat([weights_b[k].flatten().double() for k in weights_a])
    assert (a - b).norm() / a.norm() < 1e-4, float((a - b).norm() / a.norm())


# ---- failures a user can cause: one line, exit code 2 --------------------------------------------
def test_a_file_size_limit_ends_training_with_one_line_naming_the_file(data, tmp_path):
    path = tmp_path / "tok.yaml"
    path.write_text(yaml.safe_dump(recipe(data, tmp_path / "run", max_steps=2, checkpoint_every=1)))
    limited = (  # a 64 KiB file-size limit, as a full disk would stop the first checkpoint
        "import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
        "resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 16, 1 << 16)); "
        "from occworlds.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    args = [sys.executable, "-c", limited, "train", "tokenizer", "--config", str(path), "--device", "cpu"]
    run = subprocess.run(args, capture_output=True, text=True, timeout=600, check=False, cwd=REPO)
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    last = run.stderr.strip().splitlines()[-1]
    target = tmp_path / "run" / "checkpoints" / "step-00000001" / "model.safetensors"
    assert last == (
        f"error: cannot write {target}: File too large; a file-size limit stops the write (ulimit -f): raise it "
        "or write somewhere else."
    )
    assert not list((tmp_path / "run" / "checkpoints").glob(".*"))  # nothing half-written left behind


def test_resume_with_another_architecture_is_one_line(data, tmp_path, capsys):
    path = tmp_path / "tok.yaml"
    path.write_text(yaml.safe_dump(recipe(data, tmp_path / "run", max_steps=1, checkpoint_every=1)))
    assert main(["train", "tokenizer", "--config", str(path), "--device", "cpu"]) == 0
    capsys.readouterr()
    other = json.dumps({**MODEL, "tokenizer": {"grid_size": GRID, "codebook_size": 64}})
    args = ["train", "tokenizer", "--config", str(path), "--device", "cpu", "--resume", "--set", f"model={other}"]
    args += ["--set", "max_steps=2"]
    assert main(args) == 2
    err = capsys.readouterr().err
    checkpoint = tmp_path / "run" / "checkpoints" / "step-00000001"
    assert err.startswith(f"error: {checkpoint} was written by another architecture")
    assert "start this one afresh without --resume" in err and len(err.strip().splitlines()) == 1


# ---- one writer per run, resumes that cannot lie, crashes that lose nothing --------------------
def test_a_second_training_in_the_same_folder_fails_at_once_naming_the_holder(data, tmp_path):
    first = trainer(data, tmp_path, max_steps=1)
    with pytest.raises(TrainingError) as caught:
        trainer(data, tmp_path, max_steps=1)
    assert str(caught.value).startswith(f"{tmp_path} is being trained by PID {os.getpid()} on ")
    assert "one training per run folder" in str(caught.value)
    first.fit()  # finishing frees the folder
    trainer(data, tmp_path, max_steps=2, resume=True).fit()


def test_resume_refuses_a_recipe_that_trains_differently_unless_allowed(data, tmp_path):
    trainer(data, tmp_path, max_steps=2, checkpoint_every=1).fit()
    with pytest.raises(TrainingError) as caught:
        trainer(data, tmp_path, max_steps=3, resume=True, seed=5, **{"optim.lr": 1e-3})
    message = str(caught.value)
    assert "was trained with another recipe (optim.lr: 0.002 -> 0.001; seed: 0 -> 5)" in message
    assert "--allow-recipe-change" in message
    trainer(data, tmp_path, max_steps=3, resume=True, log_every=2).fit()  # logging is not training: fine
    config = TrainConfig.from_dict(recipe(data, tmp_path, max_steps=4, seed=5))
    Trainer(config, resume=True, allow_recipe_change=True, device="cpu", progress=False).fit()
    card = read_checkpoint(tmp_path / "final").card["training"]
    assert card["recipe_changed_on_resume"] == {"seed": {"checkpoint": 0, "now": 5}}


def test_crashes_at_any_moment_of_a_save_resume_from_the_newest_complete_checkpoint(data, tmp_path):
    straight = trainer(data, tmp_path / "straight", max_steps=6, checkpoint_every=1)
    straight.fit()
    run = tmp_path / "split"
    trainer(data, run, max_steps=4, checkpoint_every=1, keep_checkpoints=5).fit()
    checkpoints = run / "checkpoints"
    # A replacement of step 4 killed between its two renames: only the complete old copy is left,
    # and a killed save of step 5 left its temporary folder.
    (checkpoints / "step-00000004").rename(checkpoints / ".step-00000004.old")
    (checkpoints / ".step-00000005.k1ll3d").mkdir()
    (checkpoints / ".step-00000005.k1ll3d" / "model.safetensors").write_bytes(b"half")
    with open(run / "metrics.jsonl", "a") as log:
        log.write('{"step": 5, "lo')  # a log line torn by the kill
    resumed = trainer(data, run, max_steps=6, checkpoint_every=1, resume=True)
    assert resumed.step == 4  # the restored copy, the newest complete checkpoint
    assert sorted(p.name for p in checkpoints.iterdir() if p.name.startswith(".")) == []
    resumed.fit()
    _assert_same_state(straight, resumed)
    steps = [r["step"] for r in metrics(run)]
    assert steps == sorted(set(steps)) == [r["step"] for r in metrics(tmp_path / "straight")]


def test_a_step_already_saved_is_not_written_again(data, tmp_path, monkeypatch):
    trainer(data, tmp_path, max_steps=2, checkpoint_every=1).fit()  # the end re-saves step 2: skipped
    import occworlds.train.checkpoint as checkpoint_module

    writes = []
    monkeypatch.setattr(checkpoint_module, "save_safetensors", lambda *a, **k: writes.append(a))
    trainer(data, tmp_path, max_steps=2, checkpoint_every=1, resume=True).fit()  # nothing to train
    assert writes == []  # no second copy of step 2 on a disk that may be nearly full


KILLER = """
import os, sys, torch
from pathlib import Path
import occworlds.train.checkpoint as checkpoint

folder, stage, step = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
model = torch.nn.Linear(2, 2)
optimizer = torch.optim.AdamW(model.parameters())
real_save, real_rename = checkpoint.save_safetensors, Path.rename

def save(tensors, path, metadata=None):
    if path.name == stage:
        os._exit(9)  # killed while writing this file: no cleanup runs
    real_save(tensors, path, metadata)

def rename(self, target):
    if stage == "between renames" and self.name == f"step-{step:08d}":
        real_rename(self, target)  # the old copy moved aside ...
        os._exit(9)  # ... and killed before the new one takes its place
    return real_rename(self, target)

checkpoint.save_safetensors, Path.rename = save, rename
checkpoint.save_checkpoint(folder, step, model, optimizer, {"epoch": 0}, keep=5)
"""


@pytest.mark.parametrize(
    ("stage", "step"),
    [("model.safetensors", 3), ("training.safetensors", 3), ("between renames", 2), ("model.safetensors", 2)],
)
def test_a_kill_at_any_stage_of_a_save_leaves_a_complete_checkpoint_found_by_resume(tmp_path, stage, step):
    from occworlds.train import latest_checkpoint, recover, save_checkpoint

    model = torch.nn.Linear(2, 2)
    optimizer = torch.optim.AdamW(model.parameters())
    folder = tmp_path / "checkpoints"
    for s in (1, 2):
        save_checkpoint(folder, s, model, optimizer, {"epoch": 0})
    if step == 2:  # saving step 2 again replaces it: only a corrupt copy is replaced
        (folder / "step-00000002" / "state.json").write_text("{trunc")
    run = subprocess.run([sys.executable, "-c", KILLER, str(folder), stage, str(step)], check=False, cwd=REPO)
    assert run.returncode == 9
    assert [p for p in folder.iterdir() if p.name.startswith(".")]  # the kill left something behind
    recover(folder)
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the corrupt step 2 is skipped, with a warning
        newest = latest_checkpoint(folder)
    assert newest is not None and newest.name == ("step-00000001" if step == 2 else "step-00000002")


# ---- the command line's training -----------------------------------------------------------------
def test_max_steps_shortens_the_schedule_and_a_resumed_run_says_from_where(data, tmp_path, capsys):
    path = tmp_path / "tok.yaml"
    path.write_text(yaml.safe_dump(recipe(data, tmp_path / "run", epochs=50, checkpoint_every=1)))
    args = ["train", "tokenizer", "--config", str(path), "--device", "cpu", "--max-steps", "3"]
    assert main(args) == 0
    state = json.loads((latest_checkpoint(tmp_path / "run" / "checkpoints") / "state.json").read_text())
    assert state["scheduler"]["t_initial"] == 3  # the cosine ends at step 3, not at 50 epochs' end
    assert [r["lr"] for r in metrics(tmp_path / "run")][-1] < 2e-3 / 2
    capsys.readouterr()
    assert main([*args, "--resume"]) == 0
    checkpoint = tmp_path / "run" / "checkpoints" / "step-00000003"
    assert capsys.readouterr().out.splitlines()[0] == f"resumed from step 3 of 3 ({checkpoint})"


# ---- the logs ------------------------------------------------------------------------------------
def test_every_record_of_a_kind_has_one_schema_and_trackers_see_values_at_their_step(data, tmp_path):
    """metrics.jsonl: kind, step, epoch, elapsed_s and values, the same value names in every record of a
    kind; TensorBoard gets `<kind>/<name>` at its step and no step, epoch or elapsed_s scalars; MLflow's
    file store gets the same, and a resumed run logs into the same MLflow run."""
    pytest.importorskip("tensorboard")
    mlflow = pytest.importorskip("mlflow")
    fields = {"max_steps": 4, "val_every": 1, "data.val_root": str(data), "data.val_limit": 1}
    trainer(data, tmp_path, epochs=2, trackers=["tensorboard", "mlflow"], **fields).fit()
    lines = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert {tuple(sorted(line)) for line in lines} == {("elapsed_s", "epoch", "kind", "step", "values")}
    for kind in ("train", "val"):
        names = {tuple(sorted(line["values"])) for line in lines if line["kind"] == kind}
        assert len(names) == 1, (kind, names)
    assert "recon_miou" in next(line["values"] for line in lines if line["kind"] == "val")

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "tensorboard")).Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/loss", "train/lr", "val/recon_miou"} <= tags
    assert not tags & {"step", "epoch", "elapsed_s", "train/step", "train/epoch", "train/elapsed_s"}
    assert [e.step for e in events.Scalars("train/loss")] == [1, 2, 3, 4]

    run_id = json.loads((tmp_path / "mlflow.json").read_text())["run_id"]
    client = mlflow.tracking.MlflowClient((tmp_path / "mlruns").as_uri())
    assert [m.step for m in client.get_metric_history(run_id, "train/loss")] == [1, 2, 3, 4]
    assert client.get_run(run_id).data.params["optim.lr"] == "0.002"
    trainer(data, tmp_path, epochs=2, resume=True, trackers=["mlflow"], **{**fields, "max_steps": 6}).fit()
    assert json.loads((tmp_path / "mlflow.json").read_text())["run_id"] == run_id
    assert [m.step for m in client.get_metric_history(run_id, "train/loss")][-2:] == [5, 6]


def test_a_tracker_that_is_not_installed_is_said_in_one_line(data, tmp_path, monkeypatch, caplog):
    import builtins

    real_import = builtins.__import__

    def no_tensorboard(name, *args, **kwargs):
        if name.startswith(("torch.utils.tensorboard", "tensorboard")):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    with caplog.at_level("WARNING", logger="occworlds.train.logs"):
        trainer(data, tmp_path, max_steps=1).fit()
    (line,) = [r.getMessage() for r in caplog.records if "tensorboard" in r.getMessage()]
    assert "pip install tensorboard" in line and "\n" not in line
    assert not (tmp_path / "tensorboard").exists() and (tmp_path / "metrics.jsonl").is_file()
    with pytest.raises(ConfigError, match="trackers \\['wandb'\\] unknown"):
        trainer(data, tmp_path / "other", trackers=["wandb"])


def test_logs_of_the_flat_format_before_the_schema_are_read(tmp_path):
    (tmp_path / "metrics.jsonl").write_text(
        '{"step": 1, "epoch": 0, "loss": 2.0, "lr": 0.1, "elapsed_s": 1.5}\n'
        '{"step": 1, "epoch": 0.5, "val_recon_miou": 40.0}\n{"step": 2, "ep'  # a line torn by a kill
    )
    train, val = read_log(tmp_path)
    assert (train.kind, train.step, train.values) == ("train", 1, {"loss": 2.0, "lr": 0.1})
    assert (val.kind, val.epoch, val.values) == ("val", 0.5, {"recon_miou": 40.0})
