"""World models: the four presets and the other families, OccWorld's state dict and numerics, causality,
training, bad input."""

from __future__ import annotations

import pytest
import torch
from conftest import checkpointing_check, needs_diffusers, needs_transformers, shared_path, toy_window
from occworld_reference import ReferenceWorldModel
from safetensors.torch import load_model, save_model

import occworlds
from occworlds.convert import OCCWORLD_RULES, convert_occworld, rename_keys, split_in_proj
from occworlds.ego import compose_steps, to_next_frame
from occworlds.forecasters import OccWorldForecaster
from occworlds.models import plan_regression_loss, sample_tokens, token_cross_entropy
from occworlds.models.voxel_copy import copy_kept_voxels
from occworlds.tokenizers import TokenScale

PRESETS = ["occworld", "occworld-timemixer", "cascadeocc-plain", "cascadeocc"]
FAMILIES = [
    "cascadeocc-residual",
    "cascadeocc-dynamic-static",
    pytest.param("occllama", marks=needs_transformers),
    pytest.param("latent-flow", marks=needs_diffusers),
]
EVERY = PRESETS + FAMILIES
SMALL = {"tokenizer": {"grid_size": [32, 32, 4]}}  # the -tiny presets on an even smaller grid


def small(name: str, **overrides):
    return occworlds.build_model(f"{name}-tiny", **occworlds._utils.deep_merge(SMALL, overrides))


# ---- OccWorld faithfulness ---------------------------------------------------------------------
def official_state_dict() -> dict[str, torch.Tensor]:
    state = {}
    for line in shared_path("reference", "state_dict_keys_wm.txt").read_text().splitlines():
        key, shape, _ = line.split("\t")
        state[key] = torch.randn(*[int(s) for s in shape.split("x")]) * 0.02
    return state


def test_occworld_parameter_counts():
    model = occworlds.build_model("occworld")
    assert sum(p.numel() for p in model.parameters()) == 72_385_578
    assert sum(p.numel() for p in model.forecaster.parameters()) == 58_217_306
    assert sum(p.numel() for p in model.parameters() if p.requires_grad) == 58_217_306


def test_official_world_model_state_dict_loads_strictly():
    state = official_state_dict()
    assert len(state) == 768
    model = occworlds.build_model("occworld")
    result = model.load_state_dict(convert_occworld(state), strict=True)
    assert not result.missing_keys and not result.unexpected_keys
    ddp = {f"module.{k}": v for k, v in state.items()}
    model.load_state_dict(convert_occworld(ddp), strict=True)
    with pytest.raises(ValueError, match="not an OccWorld world-model state dict"):
        convert_occworld({"foo": torch.zeros(1)})


def test_occworld_forecaster_computes_what_the_official_layout_computes():
    torch.manual_seed(0)
    reference = ReferenceWorldModel().eval()
    official = reference.state_dict()
    ours_state = split_in_proj(rename_keys(official, OCCWORLD_RULES))
    ours_state = {k.removeprefix("forecaster."): v for k, v in ours_state.items()}
    scale = TokenScale(grid=(8, 8), codebook_size=32, code_dim=16)
    ours = OccWorldForecaster(scales=(scale,), channels=(16, 32, 64), temporal_layers=1, pose_layers=1, num_heads=2)
    ours.load_state_dict(ours_state, strict=True)
    ours.eval()
    codes = torch.randn(2, 5, 16, 8, 8)
    poses = torch.randn(2, 5, 2)
    commands = torch.nn.functional.one_hot(torch.randint(0, 3, (2, 5)), 3).float()
    with torch.no_grad():
        ref_logits, ref_poses = reference(codes, poses, commands)
        out = ours([codes], poses, commands)
    torch.testing.assert_close(out.logits[0], ref_logits, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out.poses, ref_poses, atol=1e-5, rtol=1e-5)


def test_plan_loss_is_occworlds():
    poses = torch.tensor([[[[1.0, 0.0], [0.0, 0.0], [5.0, 5.0]], [[1.0, 0.0], [0.0, 0.0], [5.0, 5.0]]]])  # (1, 2, 3, 2)
    target = torch.tensor([[[1.0, 1.0], [1.0, 1.0]]])
    commands = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0]]])
    # cumulative: mode 0 at t0 is (1, 0) vs (1, 1) -> 1; mode 1 at t1 is (0, 0) vs (2, 2) -> sqrt(8)
    expected = (1.0 + 8**0.5) / (1 * 2)
    torch.testing.assert_close(plan_regression_loss(poses, target, commands), torch.tensor(expected))


# ---- the four presets --------------------------------------------------------------------------
@pytest.mark.parametrize(  # occllama: 12,505 tokens, minutes on a CPU
    "name", [*PRESETS, "cascadeocc-residual", pytest.param("latent-flow", marks=needs_diffusers)]
)
def test_full_size_preset_builds_and_forecasts(name):
    # The preset's architecture; two sampler passes instead of ten (a forecast-time choice) and a
    # history of two frames keep it to seconds: the rollout's arithmetic is tested at tiny size.
    fewer_passes = {"forecaster": {"sampling_steps": 2}} if name == "latent-flow" else {}
    model = occworlds.build_model(name, **fewer_passes).eval()
    occ = torch.randint(0, 18, (1, 2, 200, 200, 16), dtype=torch.uint8)
    commands = torch.zeros(1, 4, 3)
    commands[..., 2] = 1
    out = model.forecast(occ, torch.zeros(1, 2, 2), commands, steps=2)
    assert out.occupancy.shape == (1, 2, 200, 200, 16)
    assert out.trajectory.shape == (1, 2, 2) and out.poses.shape == (1, 2, 3, 2)
    assert [tuple(t.shape[2:]) for t in out.tokens] == [s.grid for s in model.tokenizer.scales]


def test_presets_compose_the_ablation_rows():
    rows = {}
    for name in PRESETS:
        config = occworlds.get_config(name)
        rows[name] = (config["tokenizer"]["type"], config["forecaster"]["type"], config["forecaster"]["mixer"]["type"])
    assert rows == {
        "occworld": ("vqvae", "occworld", "plain"),
        "occworld-timemixer": ("vqvae", "occworld", "timemixer"),
        "cascadeocc-plain": ("vqvae2", "cascade", "plain"),
        "cascadeocc": ("vqvae2", "cascade", "timemixer"),
    }
    names = [*PRESETS, "cascadeocc-residual", "cascadeocc-dynamic-static", "occllama", "occllm"]
    names += ["latent-flow", "latent-diffusion"]
    assert set(occworlds.list_models("*-tiny")) == {f"{n}-tiny" for n in names}


def test_config_roundtrip_and_overrides():
    model = occworlds.build_model("cascadeocc-tiny", tokenizer={"codebook_size": 128})
    assert model.tokenizer.scales[0].codebook_size == 128
    assert model.forecaster.transformers[0].conv_out.out_channels == 128  # the forecaster follows
    again = occworlds.build_model(model.config)
    assert again.config == model.config
    assert {k: v.shape for k, v in again.state_dict().items()} == {k: v.shape for k, v in model.state_dict().items()}
    swapped = occworlds.build_model({"type": "cascadeocc-tiny", "forecaster": {"mixer": "plain"}})
    assert swapped.config["forecaster"]["mixer"] == {"type": "plain"}


@pytest.mark.parametrize("name", PRESETS)
def test_tiny_preset_trains_with_falling_loss(name):
    torch.manual_seed(0)
    assert_loss_falls(occworlds.build_model(f"{name}-tiny"), toy_window((64, 64, 8), frames=6))


@pytest.mark.parametrize("name", FAMILIES)
def test_other_families_train_with_falling_loss(name):
    torch.manual_seed(0)
    assert_loss_falls(small(name), toy_window(frames=6))


def assert_loss_falls(model, window, steps: int = 30) -> None:
    """`steps` AdamW steps on one window: the last five losses average under 0.7 of the first five."""
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    for _ in range(steps):
        torch.manual_seed(0)  # the same noise every step: a denoising loss then measures the fit
        out = model(*window)
        optimizer.zero_grad()
        out.loss.backward()
        optimizer.step()
        losses.append(out.loss.item())
    assert sum(losses[-5:]) / 5 < 0.7 * sum(losses[:5]) / 5, losses


@pytest.mark.parametrize("name", EVERY)
def test_gradients_reach_the_forecaster_only(name):
    torch.manual_seed(0)
    model = small(name)
    model(*toy_window(frames=4)).loss.backward()
    assert all(p.grad is None for p in model.tokenizer.parameters())
    missing = [n for n, p in model.forecaster.named_parameters() if p.grad is None]
    assert not missing, missing
    assert all(torch.isfinite(p.grad).all() for p in model.forecaster.parameters())


@pytest.mark.parametrize("name", ["occworld", "cascadeocc"])  # the blocks of both forecasters; mixers are inside
def test_activation_checkpointing_keeps_the_gradients_and_fewer_activations(name):
    torch.manual_seed(0)
    model, window = small(name), toy_window(frames=4)
    checkpointing_check(model, lambda: model(*window).loss)


@pytest.mark.parametrize("name", EVERY)
def test_seeded_build_is_deterministic_and_save_load_roundtrips(name, tmp_path):
    torch.manual_seed(1)
    a = small(name).eval()
    torch.manual_seed(1)
    b = small(name).eval()
    occ, poses, commands = toy_window(frames=5)
    fa, fb = (
        a.forecast(occ[:, :3], poses[:, :3], commands, steps=2),
        b.forecast(occ[:, :3], poses[:, :3], commands, steps=2),
    )
    assert torch.equal(fa.occupancy, fb.occupancy) and torch.equal(fa.trajectory, fb.trajectory)
    save_model(a, str(tmp_path / "model.safetensors"))
    c = occworlds.build_model(a.config).eval()
    load_model(c, str(tmp_path / "model.safetensors"), strict=True)
    fc = c.forecast(occ[:, :3], poses[:, :3], commands, steps=2)
    assert torch.equal(fa.occupancy, fc.occupancy) and torch.equal(fa.trajectory, fc.trajectory)


# ---- causality ---------------------------------------------------------------------------------
def _perturbed(occ, poses, commands, after: int, seed: int = 5):
    g = torch.Generator().manual_seed(seed)
    occ2, poses2, commands2 = occ.clone(), poses.clone(), commands.clone()
    occ2[:, after + 1 :] = torch.randint(0, 18, occ2[:, after + 1 :].shape, generator=g)
    poses2[:, after + 1 :] += 1.0
    commands2[:, after + 1 :] = commands2[:, after + 1 :].roll(1, dims=-1)
    return occ2, poses2, commands2


# Our options that change what the forecaster reads: each must keep causality and the cached rollout exact.
OPTIONS = {
    "faithful": {},
    "ego": {"forecaster": {"ego_conditioning": True}},
    "moving": {"forecaster": {"motion_compensation": True}, "copy_prior": True, "motion_prior": True},
    "turning": {
        "forecaster": {"motion_compensation": True, "ego_yaw": True},
        "copy_prior": True,
        "motion_prior": True,
        "ego_history": 3,
        "voxel_copy": True,
    },
}


def small_with(name: str, options: str, **fields):
    """small(name) with the OPTIONS of that name; the copy prior acts on token logits, so a latent row
    takes the others."""
    chosen = dict(OPTIONS[options])
    if name.startswith("latent-"):
        chosen.pop("copy_prior", None)
    model = small(name, **chosen, **fields)
    if model.ego_planner is not None:  # its output starts at zero: give it weights, so that it acts
        torch.nn.init.normal_(model.ego_planner.net[-1].weight, std=0.1)
    return model


@pytest.mark.parametrize("name", EVERY)
@pytest.mark.parametrize(
    ("guidance_source", "options"),
    [
        ("ground_truth", "faithful"),
        ("prediction", "faithful"),
        ("ground_truth", "ego"),
        ("prediction", "moving"),
        ("ground_truth", "turning"),
    ],
)
def test_training_pass_is_causal(name, guidance_source, options):
    """Position t predicts frame t+1. It may use frames <= t, and a cascade trained with ground-truth
    guidance also the coarser scale's answer for t+1; nothing later."""
    torch.manual_seed(0)
    model = small_with(name, options, guidance_source=guidance_source).eval()
    window = toy_window(frames=7, pose_dims=model.pose_dims)
    t = 3

    def run(window: tuple) -> occworlds.models.WorldModelOutput:
        torch.manual_seed(0)  # the same noise levels for a latent row
        return model(*window)

    with torch.no_grad():
        a = run(window)
        b = run(_perturbed(*window, after=t + 1))  # frames t+2.. changed: positions <= t unchanged
        c = run(_perturbed(*window, after=t))  # frame t+1 changed too
    for la, lb in zip(a.logits, b.logits):
        torch.testing.assert_close(la[:, : t + 1], lb[:, : t + 1], rtol=0, atol=0)
    torch.testing.assert_close(a.poses[:, : t + 1], b.poses[:, : t + 1], rtol=0, atol=0)
    cascaded = len(a.logits) > 1 and guidance_source == "ground_truth"
    known = t if cascaded else t + 1  # with ground-truth guidance position t sees the coarse frame t+1
    for la, lc in zip(a.logits, c.logits):
        torch.testing.assert_close(la[:, :known], lc[:, :known], rtol=0, atol=0)
    torch.testing.assert_close(a.poses[:, :known], c.poses[:, :known], rtol=0, atol=0)
    assert not torch.equal(a.loss, c.loss)  # the perturbed target counts (a latent row has no logits)


@pytest.mark.parametrize("name", EVERY)
def test_rollout_is_causal(name):
    torch.manual_seed(0)
    model = small(name).eval()
    occ, poses, commands = toy_window(frames=7)
    hist = (occ[:, :3], poses[:, :3])
    base = model.forecast(*hist, commands, steps=4)
    later = commands.clone()
    later[:, 5:] = later[:, 5:].roll(1, dims=-1)  # the commands of future steps 3 and 4
    changed = model.forecast(*hist, later, steps=4)
    assert torch.equal(base.occupancy[:, :3], changed.occupancy[:, :3])
    assert torch.equal(base.trajectory[:, :2], changed.trajectory[:, :2])
    assert torch.equal(base.poses[:, :3], changed.poses[:, :3])
    hold = model.forecast(*hist, commands[:, :3], steps=4, future_commands="hold")
    assert torch.equal(hold.commands, commands[:, 2:3].expand(-1, 4, -1))


@pytest.mark.parametrize("name", EVERY)
@pytest.mark.parametrize(
    ("temperature", "options"),
    [(0.0, "faithful"), (1.5, "faithful"), (0.0, "ego"), (1.5, "moving"), (0.0, "turning")],
    ids=["argmax", "sampled", "ego", "moving", "turning"],
)
def test_cached_rollout_equals_the_full_recompute(name, temperature, options):
    torch.manual_seed(0)
    # In float64: the two paths sum in different orders, and in float32 a near-tie of a random model's
    # logits (or of a sampling threshold) can flip a token and with it every later step.
    model = small_with(name, options).eval().double()
    assert model.forecaster.supports_cache
    occ, poses, commands = toy_window(frames=9, batch=2, pose_dims=model.pose_dims)
    poses, commands = poses.double(), commands.double()
    runs = []
    for use_cache in (True, False):
        generator = torch.Generator().manual_seed(1)  # the same draws in both rollouts
        runs.append(
            model.forecast(
                occ[:, :4],
                poses[:, :4],
                commands,
                steps=5,
                temperature=temperature,
                top_k=8,
                generator=generator,
                use_cache=use_cache,
            )
        )
    cached, full = runs
    assert all(torch.equal(a, b) for a, b in zip(cached.tokens, full.tokens))
    assert torch.equal(cached.occupancy, full.occupancy)
    torch.testing.assert_close(cached.trajectory, full.trajectory, rtol=0, atol=1e-5)


@pytest.mark.parametrize("name", ["occworld", "cascadeocc"])
def test_ego_conditioning_lets_the_scene_see_the_ego_motion(name):
    """Off (OccWorld, CascadeOcc), a frame's motion reaches the scene logits only through the scene
    itself; on, the scene queries read it directly."""
    torch.manual_seed(0)
    occ, poses, commands = toy_window(frames=4)
    moved = poses.clone()
    moved[:, 1] += 3.0
    for ego in (False, True):
        model = small(name, forecaster={"ego_conditioning": ego}).eval()
        with torch.no_grad():
            a, b = model(occ, poses, commands), model(occ, moved, commands)
        assert torch.equal(a.logits[-1][:, 0], b.logits[-1][:, 0])  # causal either way
        assert torch.equal(a.logits[-1][:, 1], b.logits[-1][:, 1]) != ego


@pytest.mark.parametrize("name", ["occworld", "cascadeocc"])
def test_a_dominant_copy_prior_forecasts_the_last_frame_moved_by_the_ego(name):
    torch.manual_seed(0)
    model = small(name, forecaster={"motion_compensation": True}, copy_prior=True, copy_prior_gain=1e4).eval()
    occ, poses, commands = toy_window(frames=6)
    poses[:, 2] = torch.tensor([-2.0, 6.0])  # the last observed step: 6 m ahead, 2 m to the right
    forecast = model.forecast(occ[:, :3], poses[:, :3], commands, steps=1)
    last = [t[:, -1:] for t in model.tokenizer.encode(occ[:, 2:3])]  # [(B, 1, h, w)]
    extent = model.forecaster.cfg.grid_extent
    for predicted, tokens in zip(forecast.tokens, last):
        moved = to_next_frame(tokens[:, :, None].float(), poses[:, 2:3], extent, mode="nearest")[:, :, 0]
        assert torch.equal(predicted, moved.long())
        assert not torch.equal(predicted, tokens)  # it did move


@pytest.mark.parametrize("name", ["occworld", "cascadeocc", "cascadeocc-dynamic-static"])
def test_voxel_copy_moves_the_kept_voxels_and_decodes_the_rest(name):
    def build(voxel_copy: bool) -> occworlds.models.WorldModel:
        torch.manual_seed(0)  # the same weights: the option has none
        options = {"copy_prior": True, "copy_prior_gain": 1e4, "voxel_copy": voxel_copy}
        return small(name, forecaster={"motion_compensation": True, "ego_yaw": True}, **options).eval()

    model = build(voxel_copy=True)
    occ, poses, commands = toy_window(frames=6, pose_dims=3)
    poses[:, 2] = torch.tensor([-0.8, 2.4, 0.1])  # the last observed step: 2.4 m ahead, 0.8 m right, a left turn
    plain = build(voxel_copy=False).forecast(occ[:, :3], poses[:, :3], commands, steps=2)
    copied = model.forecast(occ[:, :3], poses[:, :3], commands, steps=2)
    assert torch.equal(plain.tokens[-1], copied.tokens[-1]) and torch.equal(plain.poses, copied.poses)
    # Every token is the copy, so every voxel is the last frame's, moved to the nearest voxel by the
    # steps into each forecast frame, composed: one resampling, not one per step.
    planned = (copied.poses[:, 0] * copied.commands[:, 0, :, None]).sum(1)  # (B, P): the step into frame 2
    steps = torch.stack([poses[:, 2], planned], 1)  # (B, 2, P)
    columns = occ[:, 2].permute(0, 3, 1, 2)[:, None].float()  # (B, 1, Z, X, Y)
    for s, pose in enumerate(compose_steps(steps).unbind(1)):
        moved = to_next_frame(columns, pose[:, None], model.forecaster.cfg.grid_extent, mode="nearest")
        assert torch.equal(copied.occupancy[:, s], moved[:, 0].round().long().permute(0, 2, 3, 1))
    assert not torch.equal(copied.occupancy, plain.occupancy)  # decoding does not give the voxels back

    finest = [t for t in copied.tokens if t.shape[2:] == copied.tokens[-1].shape[2:]]  # what forecast() reads

    def tokens(*ids: int) -> list[torch.Tensor]:  # one id per frame, everywhere in it, on the finest grid(s)
        return [torch.tensor(ids).view(1, 3, 1, 1).expand(t.shape[0], 3, *t.shape[2:]) for t in finest]

    # Where no token is the copy, the decoded voxels are kept as they are; with two grids of that size
    # (dynamic and static), a change in either counts.
    extent = model.forecaster.cfg.grid_extent
    changed = copy_kept_voxels(occ[:, 2], plain.occupancy, tokens(0, 1, 2), steps, extent)
    assert torch.equal(changed, plain.occupancy)
    if len(finest) > 1:
        one_changed = tokens(0, 1, 2)[:1] + tokens(0, 0, 0)[1:]
        assert torch.equal(copy_kept_voxels(occ[:, 2], plain.occupancy, one_changed, steps, extent), plain.occupancy)
    # A token decoded at the first step and kept at the second: the first step's voxels, moved.
    decoded_then_moved = copy_kept_voxels(occ[:, 2], plain.occupancy, tokens(0, 1, 1), steps, extent)
    assert torch.equal(decoded_then_moved[:, 0], plain.occupancy[:, 0])
    columns = plain.occupancy[:, 0].permute(0, 3, 1, 2)[:, None].float()
    moved = to_next_frame(columns, steps[:, 1:], model.forecaster.cfg.grid_extent, mode="nearest")
    assert torch.equal(decoded_then_moved[:, 1], moved[:, 0].round().long().permute(0, 2, 3, 1))


def test_changed_tokens_can_keep_the_observed_static_world_and_take_only_what_moves_from_the_decoding():
    """voxel_copy_static: a changed token's static voxels are the observed frame's moved into the frame;
    where the decoding or that copy gives a movable class, the decoding decides."""
    X, Y, Z, extent = 8, 8, 2, (3.2, 3.2)
    road, building, car, free = 11, 15, 4, 17
    last = torch.full((1, X, Y, Z), free)
    last[..., 0] = road
    last[0, 6, :, 1] = building
    last[0, 2, 2, 1] = car  # a car that drives off
    decoded = torch.full((1, 1, X, Y, Z), free)
    decoded[..., 0] = building  # the decoding gets the ground wrong ...
    decoded[0, 0, 4, 4, 1] = car  # ... and puts the car here
    steps = torch.zeros(1, 1, 3)  # the ego stands still
    changed = [torch.tensor([0, 1]).view(1, 2, 1, 1).expand(1, 2, 2, 2)]  # every token changes
    movable = torch.zeros(18, dtype=torch.bool)
    movable[car] = True
    assert torch.equal(copy_kept_voxels(last, decoded, changed, steps, extent), decoded)  # decoded whole
    kept = copy_kept_voxels(last, decoded, changed, steps, extent, movable=movable)[0, 0]
    assert (kept[..., 0] == road).all() and (kept[6, :, 1] == building).all()  # the static world as observed
    assert kept[4, 4, 1] == car and kept[2, 2, 1] == free  # the car where the decoding drives it, gone from before
    assert (kept != last[0]).sum() == 2


@pytest.mark.parametrize("name", ["occworld", "cascadeocc"])
def test_the_motion_prior_plans_constant_velocity_before_training(name):
    torch.manual_seed(0)
    model = small(name, motion_prior=True).eval()
    last = model.forecaster.pose_decoder[-1]
    torch.nn.init.zeros_(last.weight), torch.nn.init.zeros_(last.bias)  # the decoder adds nothing
    occ, poses, commands = toy_window(frames=7)
    forecast = model.forecast(occ[:, :3], poses[:, :3], commands, steps=4)
    steps = torch.arange(1, 5, dtype=poses.dtype)[None, :, None]
    torch.testing.assert_close(forecast.trajectory, poses[:, 2:3] * steps)


def test_scheduled_sampling_feeds_the_models_own_tokens_in_training_only():
    torch.manual_seed(0)
    window = toy_window(frames=5)
    teacher = small("cascadeocc")
    mixed = small("cascadeocc", scheduled_sampling=1.0)
    mixed.load_state_dict(teacher.state_dict())
    a, b = teacher(*window), mixed(*window)
    for la, lb in zip(a.logits, b.logits):
        torch.testing.assert_close(la[:, 0], lb[:, 0])  # frame 0 is always the truth
        assert not torch.allclose(la[:, 1:], lb[:, 1:])  # later inputs were the model's own argmax
    b.loss.backward()
    assert all(p.grad is not None for p in mixed.forecaster.parameters())
    mixed.eval()
    with torch.no_grad():  # evaluation never mixes
        assert torch.equal(mixed(*window).logits[-1], teacher.eval()(*window).logits[-1])
    with pytest.raises(occworlds.ConfigError, match="probability"):
        small("occworld", scheduled_sampling=1.5)


def test_sampling_options():
    logits = torch.randn(2, 10, 3, 3)
    assert torch.equal(sample_tokens(logits), logits.argmax(1))
    assert torch.equal(sample_tokens(logits, temperature=1.0, top_k=1), logits.argmax(1))
    g = torch.Generator().manual_seed(0)
    ids = sample_tokens(logits, temperature=2.0, top_k=3, generator=g)
    top3 = logits.topk(3, dim=1).indices
    assert ((ids[:, None] == top3).any(1)).all()


# ---- bad input ---------------------------------------------------------------------------------
def test_bad_input_errors():
    model = small("occworld")
    occ, poses, commands = toy_window(frames=4)
    with pytest.raises(ValueError, match=r"one pose per occupancy frame"):
        model(occ, poses[:, :3], commands[:, :3])
    with pytest.raises(ValueError, match=r"at least 2 frames"):
        model(occ[:, :1], poses[:, :1], commands[:, :1])
    nan = poses.clone()
    nan[0, 2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"NaN or inf \(first at batch 0, frame 2\)"):
        model(occ, nan, commands)
    with pytest.raises(ValueError, match=r"commands must be \(B, 6, 3\) \(the history and every future step\)"):
        model.forecast(occ, poses, commands, steps=2)
    with pytest.raises(ValueError, match=r"an observed frame and a step"):
        model.forecast(occ[:, :0], poses[:, :0], commands, steps=2)
    with pytest.raises(ValueError, match=r"exceed the forecaster's max_frames = 15"):
        model.forecast(occ, poses, torch.cat([commands] * 5, 1), steps=16)
    with pytest.raises(ValueError, match=r"class ids in"):
        model(occ + 18, poses, commands)
    with torch.no_grad():
        other_window = model.tokenizer.quantize(occ[:, :3])
    shapes = r"ids of shapes \[\(1, 3, 16, 16\)\] for occ of \(B, T\) = \(1, 4\): expected \[\(1, 4, 16, 16\)\]"
    with pytest.raises(ValueError, match=shapes):
        model(occ, poses, commands, quantized=other_window)


def test_tokenizer_scales_must_match_the_forecaster():
    with pytest.raises(
        occworlds.ConfigError, match=r"occworld forecaster forecasts one token scale; the tokenizer has 3"
    ):
        occworlds.build_model("occworld-tiny", tokenizer={"type": "vqvae2"})
    wrong = [{"grid": [4, 4], "codebook_size": 9, "code_dim": 64}]
    with pytest.raises(occworlds.ConfigError, match=r"scales is set by the component that builds it"):
        occworlds.build_model("occworld-tiny", forecaster={"scales": wrong})  # the tokenizer gives them
    with pytest.raises(ValueError, match=r"needs guide"):
        model = small("cascadeocc")
        codes = [torch.zeros(1, 2, s.code_dim, *s.grid) for s in model.tokenizer.scales]
        model.forecaster(codes, torch.zeros(1, 2, 2), torch.eye(3)[None, :2])


def test_the_soft_token_loss_is_the_kl_divergence_from_the_targets():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 3, 8, 4, 5, generator=g, requires_grad=True)  # (B, T, V, h, w)
    soft = torch.randn(2, 3, 4, 5, 8, generator=g).mul(3).softmax(-1)  # (B, T, h, w, V)
    soft[..., 0] = 0.0  # codes of probability 0 count 0 log 0 = 0
    soft = soft / soft.sum(-1, keepdim=True)
    q = logits.movedim(2, -1).log_softmax(-1)
    expected = (torch.xlogy(soft, soft) - soft * q).sum(-1).mean()
    loss = token_cross_entropy(logits, soft)
    torch.testing.assert_close(loss, expected)
    (grad,) = torch.autograd.grad(loss, logits)
    (want,) = torch.autograd.grad(expected, logits)
    torch.testing.assert_close(grad, want)
    matched = soft.clamp_min(1e-12).log().movedim(-1, 2)  # a prediction equal to the targets
    assert token_cross_entropy(matched, soft).abs() < 1e-5


# ---- the flow head ------------------------------------------------------------------------------
def toy_flow(occ: torch.Tensor) -> torch.Tensor:
    """(B, T, X, Y, Z, 2) flow of the toy scenes: the cars (class 4) drive at 4 m/s along x, 1 m/s along -y."""
    return (occ == 4)[..., None] * torch.tensor([4.0, -1.0])


def test_token_flow_averages_each_columns_moving_voxels_and_says_which_tokens_move():
    from occworlds.models.flow_head import flow_loss, token_flow

    flow = torch.zeros(1, 1, 4, 4, 2, 2)
    flow[0, 0, 0, 0, 0] = torch.tensor([2.0, 0.0])  # one moving voxel of the first 2 x 2 x 2 column...
    flow[0, 0, 1, 1, 1] = torch.tensor([4.0, 2.0])  # ...and another: the mean of the two, not of all eight
    target, moving = token_flow(flow, (2, 2))
    assert target.shape == (1, 1, 2, 2, 2) and moving.tolist() == [[[[True, False], [False, False]]]]
    torch.testing.assert_close(target[0, 0, :, 0, 0], torch.tensor([3.0, 1.0]))
    assert target[0, 0, :, 1:].abs().sum() == 0 and target[0, 0, :, 0, 1].abs().sum() == 0
    # Balanced: a prediction of no motion anywhere costs the moving token's whole squared error (3^2 + 1^2),
    # not a quarter of it.
    assert flow_loss(torch.zeros_like(target), target, moving).item() == pytest.approx(10.0)
    assert flow_loss(target, target, moving).item() == 0


@pytest.mark.parametrize("name", ["occworld", "cascadeocc"])
def test_a_flow_head_learns_how_each_frame_moves_and_a_forecast_returns_it(name):
    torch.manual_seed(0)
    model = small(name, flow_head=True)
    occ, poses, commands = toy_window(frames=6)
    flow = toy_flow(occ)
    before = model(occ, poses, commands, flow=flow).losses["flow"].item()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    for _ in range(25):
        optimizer.zero_grad()
        model(occ, poses, commands, flow=flow).loss.backward()
        optimizer.step()
    after = model(occ, poses, commands, flow=flow).losses["flow"].item()
    assert after < 0.6 * before, (before, after)
    model.eval()
    history, future_commands = occ[:, :4], torch.eye(3)[[2] * 6][None]
    out = model.forecast(history, poses[:, :4], future_commands, steps=2)
    grid = model.tokenizer.scales[-1].grid
    assert out.flow.shape == (1, 2, 2, *grid) and out.flow.dtype == torch.float32
    torch.testing.assert_close(model.forecast(history, poses[:, :4], future_commands, steps=2).flow, out.flow)
    full = model.forecast(history, poses[:, :4], future_commands, steps=2, use_cache=False).flow
    torch.testing.assert_close(full, out.flow, atol=1e-4, rtol=1e-4)  # the cache changes only the rounding
    assert small(name).eval().forecast(history, poses[:, :4], future_commands, steps=2).flow is None


def test_a_flow_head_is_saved_and_loaded_with_its_model(tmp_path):
    torch.manual_seed(0)
    model = small("cascadeocc", flow_head=True, flow_head_channels=8).eval()
    torch.nn.init.normal_(model.flow_head.net[-1].weight)  # not the zeros a new head starts from
    model.save_pretrained(tmp_path)
    loaded = occworlds.from_pretrained(tmp_path).eval()
    occ, poses, _ = toy_window(frames=4)
    commands = torch.eye(3)[[2] * 6][None]
    torch.testing.assert_close(
        loaded.forecast(occ, poses, commands, steps=2).flow, model.forecast(occ, poses, commands, steps=2).flow
    )


def test_a_flow_head_without_its_target_or_with_a_wrong_one_is_refused_saying_what_it_needs():
    model = small("occworld", flow_head=True)
    occ, poses, commands = toy_window(frames=4)
    with pytest.raises(occworlds.errors.InputError, match="pass flow="):
        model(occ, poses, commands)
    with pytest.raises(occworlds.errors.InputError, match=r"flow must be finite \(1, 4, 32, 32, 4, 2\)"):
        model(occ, poses, commands, flow=toy_flow(occ)[..., :1])
    nan = toy_flow(occ)
    nan[0, 0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(occworlds.errors.InputError, match="non-finite"):
        model(occ, poses, commands, flow=nan)
    with pytest.raises(occworlds.config.ConfigError, match="flow_loss_weight must be >= 0"):
        small("occworld", flow_head=True, flow_loss_weight=-1.0)
