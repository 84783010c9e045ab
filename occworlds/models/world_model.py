"""The world model: a frozen tokenizer, a forecaster, the stage-2 loss and the autoregressive rollout.

Training (teacher forcing, OccWorld ``TransVQVAE.forward_train_with_plan``): encode T+1 frames, feed
frames 0..T-1 with their ego motion and commands, and predict the tokens and motion of frames 1..T.
Forecasting (OccWorld ``forward_autoreg_with_pose``): observe a history (OccWorld: 5 frames, the current
one included), then repeatedly predict the next frame from everything so far, append its tokens and
its planned motion (the mode of that frame's command, re-encoded with it), and finally decode tokens
to occupancy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from ..config import ConfigError, build
from ..contract import OccupancySpec, check_commands, check_ego, check_occupancy
from ..ego import compose_steps, lidar_offset
from ..errors import InputError
from ..forecasters.base import Forecaster, ForecastOutput, Guide, RolloutCache
from ..hub import HubMixin
from ..precision import is_exact_arithmetic
from ..registry import register, register_base
from ..tokenizers.base import QuantizedScale, Tokenizer, lookup_codes
from .agent_forecaster import AgentForecaster
from .agent_motion import movable_classes, move_agents, move_by_flow, observed_steps
from .config import WORLD_MODEL_TYPE, WorldModelConfig
from .ego_planner import EgoHistoryPlanner
from .flow_head import FlowHead, flow_loss, token_flow
from .losses import plan_regression_loss, plan_step_loss, token_cross_entropy
from .voxel_copy import copy_kept_voxels

__all__ = ["COPY_OPTIONS", "OBSERVED_INPUTS", "Forecast", "Rollout", "WorldModel", "WorldModelOutput", "sample_tokens"]

# The options that change only how a forecast copies the voxels of the tokens it keeps, after the rollout
# and the decoding: one rollout serves any setting of them (WorldModel.forecast_copies).
COPY_OPTIONS = ("voxel_copy", "voxel_copy_origin", "voxel_copy_static", "copy_agents")
# Every field of the observed frames, beyond occupancy, ego steps and commands, that some setting of them reads.
OBSERVED_INPUTS = ("agents", "ego2global", "lidar2ego")


def _observed_inputs(cfg: WorldModelConfig) -> tuple[str, ...]:
    """What a forecast under `cfg` reads of :data:`OBSERVED_INPUTS`."""
    if cfg.copy_agents in ("last_step", "forecast"):
        return OBSERVED_INPUTS
    return ("lidar2ego",) if cfg.voxel_copy_origin == "ego" else ()


class WorldModelOutput(NamedTuple):
    """The teacher-forced pass of :meth:`WorldModel.forward`: the stage-2 loss and what it was computed from."""

    loss: torch.Tensor  # () weighted stage-2 loss
    losses: dict[str, torch.Tensor]  # unweighted: "tokens/k" per scale (coarse first) or "latent/0", "pose", "flow"
    logits: list[torch.Tensor]  # [(B, T, V_k, h_k, w_k)] predictions of frames 1..T; none for a latent forecaster
    poses: torch.Tensor  # (B, T, M, P) predicted motion of frames 1..T per mode (P = model.pose_dims)
    targets: list[torch.Tensor]  # [(B, T, h_k, w_k)] token ids of frames 1..T


class Forecast(NamedTuple):
    """The result of :meth:`WorldModel.forecast`: future occupancy, the planned trajectory and the tokens."""

    occupancy: torch.Tensor  # (B, S, X, Y, Z) predicted class ids of the S future frames
    trajectory: torch.Tensor  # (B, S, 2) planned ego positions: the chosen modes' steps composed (occworlds.ego)
    poses: torch.Tensor  # (B, S, M, P) predicted motion of every step for every mode
    commands: torch.Tensor  # (B, S, 3) the command that chose each step's mode
    tokens: list[torch.Tensor]  # [(B, S, h_k, w_k)] predicted tokens, coarse first
    # (B, S, C, h, w) the flow head's flow of the frame before each forecast frame (the last observed one
    # first), how it moves into that forecast frame: on the finest token grid, m/s along the frame's ego
    # x and y; None without a flow head (models.flow_head)
    flow: torch.Tensor | None = None


class Rollout(NamedTuple):
    """The token-space part of a forecast (:meth:`WorldModel.rollout`)."""

    tokens: list[torch.Tensor]  # [(B, S, h_k, w_k)] predicted tokens, coarse first
    poses: torch.Tensor  # (B, S, M, P) predicted motion of every step for every mode
    flow: torch.Tensor | None  # (B, S, C, h, w) the flow head's at each step (Forecast.flow); None without one


def sample_tokens(
    logits: torch.Tensor, temperature: float = 0.0, top_k: int | None = None, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Code logits (B, V, h, w) -> ids (B, h, w): argmax when temperature is 0, else sampled from
    softmax(logits / temperature) restricted to the top_k codes."""
    if temperature <= 0:
        return logits.argmax(1)
    B, V, h, w = logits.shape
    flat = logits.float().permute(0, 2, 3, 1).reshape(-1, V) / temperature
    if top_k is not None and top_k < V:
        kth = flat.topk(top_k, dim=-1).values[:, -1:]
        flat = flat.masked_fill(flat < kth, float("-inf"))
    ids = torch.multinomial(flat.softmax(-1), 1, generator=generator)
    return ids.view(B, h, w)


@register("model", WORLD_MODEL_TYPE)
@register_base("model")
class WorldModel(nn.Module, HubMixin):
    """Tokenizer + forecaster, composed from a model config (see :func:`occworlds.build_model`).

    The tokenizer is frozen, as in OccWorld's stage 2: it stays in eval mode and gets no gradient;
    train it alone first (``model.tokenizer``), then the forecaster.
    """

    Config: ClassVar[type[WorldModelConfig]] = WorldModelConfig

    def __init__(self, config: WorldModelConfig) -> None:
        super().__init__()
        self.cfg = config
        self.tokenizer: Tokenizer = build("tokenizer", config.tokenizer)
        scales = self.tokenizer.scales
        # The scales are structural: a spec that gives them is refused (config.resolve_spec).
        forecaster = {**config.forecaster, "scales": [s.to_dict() for s in scales]}
        self.forecaster: Forecaster = build("forecaster", forecaster)
        weights = config.token_loss_weights
        if weights is not None and len(weights) != len(scales):
            raise ConfigError(f"token_loss_weights has {len(weights)} entries for {len(scales)} scales.")
        if self.forecaster.predicts_latents and (config.copy_prior or config.soft_labels or config.flow_head):
            raise ConfigError(
                f"The {config.forecaster['type']!r} forecaster predicts continuous latents, which the token "
                "options copy_prior, soft_labels and flow_head do not apply to: set them to false."
            )
        self.tokenizer.requires_grad_(False)
        self.tokenizer.eval()
        self.copy_gain = nn.Parameter(torch.full((len(scales),), config.copy_prior_gain)) if config.copy_prior else None
        self.ego_planner = (
            EgoHistoryPlanner(config.ego_history, self.forecaster.pose_dims, self.forecaster.cfg.num_modes)
            if config.ego_history
            else None
        )
        self.flow_head = FlowHead(scales[-1].code_dim, config.flow_head_channels) if config.flow_head else None
        self.agent_forecaster = None
        if config.agent_forecaster:  # fitted apart on the boxes before stage 2 (occworlds.train.agent_fit), then frozen
            self.agent_forecaster = AgentForecaster(
                config.agent_history, self.occupancy.num_classes, modes=config.agent_modes
            )
            self.agent_forecaster.requires_grad_(False)

    @property
    def config(self) -> dict[str, Any]:
        """The full resolved config: ``build_model(model.config)`` rebuilds this architecture. Its
        ``type`` is ``world-model`` (the composition, every part given), or the registered name of a
        subclass; ``preset`` records what it was merged over, as provenance."""
        return {"type": getattr(type(self), "registered_name", WORLD_MODEL_TYPE), **self.cfg.to_dict()}

    @property
    def name(self) -> str:
        """The preset it was built from, or ``world-model`` for a composition of parts."""
        return self.cfg.preset or WORLD_MODEL_TYPE

    @property
    def occupancy(self) -> OccupancySpec:
        """The occupancy this model expects (its tokenizer's; see :attr:`Tokenizer.occupancy`)."""
        return self.tokenizer.occupancy

    @occupancy.setter
    def occupancy(self, spec: OccupancySpec) -> None:
        self.tokenizer.occupancy = spec

    @property
    def observed_inputs(self) -> tuple[str, ...]:
        """The fields of the observed frames, beyond occupancy, ego steps and commands, that
        :meth:`forecast` takes (as keywords of those names, the history's part of a window): the agents'
        boxes and the poses their motion is read in, with ``copy_agents="last_step"`` or ``"forecast"``; the lidar's
        mounting, with ``voxel_copy_origin="ego"``."""
        return _observed_inputs(self.cfg)

    @property
    def pose_dims(self) -> int:
        """Columns of the ego steps it reads and plans: 2 (x, y) or, with ``ego_yaw``, 3 (x, y, yaw);
        :func:`occworlds.ego.ego_steps` gives them from a window."""
        return self.forecaster.pose_dims

    def train(self, mode: bool = True) -> WorldModel:
        super().train(mode)
        self.tokenizer.eval()  # frozen: no quantizer statistics updates, no dropout
        return self

    # ---- training ---------------------------------------------------------------------------
    def forward(
        self,
        occ: torch.Tensor,
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        quantized: list[QuantizedScale] | None = None,
        flow: torch.Tensor | None = None,
    ) -> WorldModelOutput:
        """Teacher-forced stage-2 loss on a window of T+1 frames.

        occ ``(B, T+1, X, Y, Z)``, rel_poses ``(B, T+1, P)`` (P = :attr:`pose_dims`), commands ``(B, T+1, 3)``;
        `quantized`: the frozen tokenizer's ``quantize(occ)`` where the caller has it already (training's
        :class:`~occworlds.train.token_cache.TokenCache`), else it is computed here; `flow`
        ``(B, T+1, X, Y, Z, C)``: the window's per-voxel flow, m/s, whose frames 0..T-1 the ``flow_head`` learns.
        """
        self._check_window(occ, rel_poses, commands, minimum=2)
        self._check_flow(occ, flow)
        if quantized is None:
            with torch.no_grad():
                quantized = self.tokenizer.quantize(occ)
        else:
            self._check_quantized(occ, quantized)
        codes = [q.codes.detach() for q in quantized]
        targets = [q.indices[:, 1:] for q in quantized]
        books = self.tokenizer.codebooks()

        def guide(k: int, logits: torch.Tensor) -> torch.Tensor:
            if self.cfg.guidance_source == "ground_truth":
                return codes[k][:, 1:]
            return lookup_codes(logits.argmax(2), books[k]).detach()

        inputs = [c[:, :-1] for c in codes]  # frames 0..T-1, (B, T, D_k, h_k, w_k)
        if self.training and self.cfg.scheduled_sampling > 0:
            inputs = self._with_own_predictions(inputs, rel_poses[:, :-1], commands[:, :-1], guide)
        if self.forecaster.predicts_latents:  # learned by denoising the next frames' continuous latents
            error, poses = self.forecaster.denoising_loss(
                inputs, [q.features[:, 1:] for q in quantized], rel_poses[:, :-1], commands[:, :-1]
            )
            out = self._with_plan_terms(ForecastOutput([], poses, [poses]), rel_poses[:, :-1], commands[:, :-1])
            terms = {"latent/0": error}
        else:
            out = self.predict(inputs, rel_poses[:, :-1], commands[:, :-1], guide=guide)
            if self.cfg.soft_labels:
                with torch.no_grad():
                    features = [q.features[:, 1:] for q in quantized]
                    soft = self.tokenizer.soft_labels(features, self.cfg.soft_label_temperature)
            terms = {
                f"tokens/{k}": token_cross_entropy(logits, soft[k] if self.cfg.soft_labels else targets[k])
                for k, logits in enumerate(out.logits)
            }
        plan_loss = plan_regression_loss if self.cfg.plan_loss == "occworld" else plan_step_loss
        target, modes = rel_poses[:, 1:], commands[:, 1:]
        pose_terms = [plan_loss(p, target, modes, self.cfg.yaw_loss_metres) for p in out.scale_poses]
        losses = {**terms, "pose": torch.stack(pose_terms).mean()}  # every scale's estimate, equally
        weights = self.cfg.token_loss_weights or (1.0,) * len(terms)
        loss = sum(w * term for w, term in zip(weights, terms.values()))
        loss = loss + self.cfg.pose_loss_weight * losses["pose"]
        if self.flow_head is not None:  # frame t's flow from frames t-1 and t and the prediction of frame t+1
            previous = torch.cat([inputs[-1][:, :1], inputs[-1][:, :-1]], 1)  # frame 0 stands in for frame -1
            predicted = self.flow_head(previous, inputs[-1], out.logits[-1], books[-1])
            losses["flow"] = flow_loss(predicted, *token_flow(flow[:, :-1], self.tokenizer.scales[-1].grid))
            loss = loss + self.cfg.flow_loss_weight * losses["flow"]
        return WorldModelOutput(loss, losses, out.logits, out.poses, targets)

    @torch.no_grad()
    def _with_own_predictions(
        self, inputs: list[torch.Tensor], rel_poses: torch.Tensor, commands: torch.Tensor, guide: Guide
    ) -> list[torch.Tensor]:
        """The input codes with each token of frames 1..T-1 replaced, with probability
        ``scheduled_sampling``, by the code a teacher-forced pass predicts for it (its argmax)."""
        first = self.predict(inputs, rel_poses, commands, guide=guide)
        mixed = []
        for codes, logits, book in zip(inputs, first.logits, self.tokenizer.codebooks()):
            predicted = lookup_codes(logits[:, :-1].argmax(2), book)  # position t predicts frame t+1
            swap = torch.rand(predicted[:, :, :1].shape, device=codes.device) < self.cfg.scheduled_sampling
            mixed.append(torch.cat([codes[:, :1], torch.where(swap, predicted, codes[:, 1:])], 1))
        return mixed

    def predict(
        self,
        codes: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        *,
        guide: Guide,
        cache: RolloutCache | None = None,
    ) -> ForecastOutput:
        """The forecaster's pass (see :class:`Forecaster`), its code logits on top of the copy prior
        when ``copy_prior`` is on (the guide of a finer scale sees the coarser one's logits with it),
        its planned steps with the terms of ``motion_prior`` and ``ego_history``."""
        if self.copy_gain is None:
            out = self.forecaster(codes, rel_poses, commands, guide=guide, cache=cache)
            if out.latents is not None:  # a latent forecaster's next frames: every code's affinity to them
                out = out._replace(logits=self.tokenizer.code_affinities(out.latents))
            return self._with_plan_terms(out, rel_poses, commands, cache)
        # The code at the same place one frame earlier: moved by the ego step to the nearest token, so
        # it is still a code vector, and its own nearest code.
        previous = [self.forecaster.query_codes(c, rel_poses, mode="nearest") for c in codes]
        ids = [a.argmax(2) for a in self.tokenizer.code_affinities(previous)]  # (B, T, h, w)
        prior = [  # (B, T, V, h, w): the gain on the copied code, 0 elsewhere
            g * F.one_hot(i, scale.codebook_size).movedim(-1, 2).to(g.dtype)
            for i, g, scale in zip(ids, self.copy_gain, self.tokenizer.scales)
        ]

        def with_prior(k: int, logits: torch.Tensor) -> torch.Tensor:
            return guide(k, logits + prior[k])

        out = self.forecaster(codes, rel_poses, commands, guide=with_prior, cache=cache)
        out = out._replace(logits=[logits + p for logits, p in zip(out.logits, prior)])
        return self._with_plan_terms(out, rel_poses, commands, cache)

    def _with_plan_terms(
        self, out: ForecastOutput, rel_poses: torch.Tensor, commands: torch.Tensor, cache: RolloutCache | None = None
    ) -> ForecastOutput:
        """The forecaster's planned steps plus the options' terms, added to every mode and every scale's
        estimate: frame t's step (``motion_prior``) and the ego-history planner's correction."""
        terms = []
        if self.cfg.motion_prior:
            terms.append(rel_poses[:, :, None])  # (B, T, 1, P): frame t's motion, for every mode
        if self.ego_planner is not None:
            terms.append(self.ego_planner(rel_poses, commands, None if cache is None else cache.slot(self.ego_planner)))
        if not terms:
            return out
        term = sum(terms)
        return out._replace(poses=out.poses + term, scale_poses=[p + term for p in out.scale_poses])

    # ---- rollout ----------------------------------------------------------------------------
    @torch.no_grad()
    def forecast(
        self,
        occ: torch.Tensor,
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        steps: int = 6,
        *,
        temperature: float = 0.0,
        top_k: int | None = None,
        generator: torch.Generator | None = None,
        future_commands: Literal["ground_truth", "hold"] = "ground_truth",
        future_poses: torch.Tensor | None = None,
        use_cache: bool = True,
        agents: dict[str, torch.Tensor] | None = None,
        ego2global: torch.Tensor | None = None,
        lidar2ego: torch.Tensor | None = None,
    ) -> Forecast:
        """Observe a history and forecast `steps` frames and the ego trajectory.

        occ ``(B, H, X, Y, Z)`` and rel_poses ``(B, H, P)`` (P = :attr:`pose_dims`) are the H observed
        frames (OccWorld: 5, the current one last). commands: ``(B, H + steps, 3)`` with
        ``future_commands="ground_truth"``, the future frames' commands choosing each step's mode as
        OccWorld does (derived from the ego's own future: a leak, OccWorld issue #30); or ``(B, H, 3)``
        with ``"hold"``, the current command kept. Tokens are the argmax unless a temperature (and
        top_k) is given.

        `future_poses` ``(B, steps, P)``, the true ego steps of the forecast frames (rel_poses of frames
        H .. H+steps-1), conditions every step on the true trajectory instead of the planned one: the
        "GT trajectory" setting of DOME and its peers, which is not comparable with planned rollouts.
        The planned motions are still returned.

        With `use_cache` (and a forecaster that supports it) each frame goes through the forecaster
        once, its temporal layers remembering the earlier frames; otherwise every step reruns it over
        all frames, as OccWorld does. Both give the same tokens and trajectories.

        With ``copy_agents="last_step"`` the history's agents (a window's ``agents``: per frame
        ``boxes`` (B, H, N, 7) and their futures' fields, :data:`~occworlds.data.index.BOX_FIELDS`), its
        ``ego2global`` and ``lidar2ego`` (B, H, 4, 4) say how each agent last moved; only the last two
        frames are read. With ``voxel_copy_origin="ego"`` the last frame's ``lidar2ego`` says where the
        lidar, whose steps rel_poses are, sits from the ego origin.
        """
        return self.forecast_copies(
            occ,
            rel_poses,
            commands,
            steps,
            copies=[{}],
            temperature=temperature,
            top_k=top_k,
            generator=generator,
            future_commands=future_commands,
            future_poses=future_poses,
            use_cache=use_cache,
            agents=agents,
            ego2global=ego2global,
            lidar2ego=lidar2ego,
        )[0]

    @torch.no_grad()
    def forecast_copies(
        self,
        occ: torch.Tensor,
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        steps: int = 6,
        *,
        copies: Sequence[Mapping[str, Any]],
        temperature: float = 0.0,
        top_k: int | None = None,
        generator: torch.Generator | None = None,
        future_commands: Literal["ground_truth", "hold"] = "ground_truth",
        future_poses: torch.Tensor | None = None,
        use_cache: bool = True,
        agents: dict[str, torch.Tensor] | None = None,
        ego2global: torch.Tensor | None = None,
        lidar2ego: torch.Tensor | None = None,
    ) -> list[Forecast]:
        """:meth:`forecast` once for each of `copies`, a setting of :data:`COPY_OPTIONS` over this model's
        config (``{}``: as it is; ``{"copy_agents": "last_step", "voxel_copy_origin": "ego"}``), all from
        one rollout: they change only how the kept tokens' voxels are copied, so the tokens and the plan
        are the same in every one. The observed fields are those any of them reads."""
        if unknown := sorted({key for copy in copies for key in copy} - set(COPY_OPTIONS)):
            raise InputError(f"copies may set {', '.join(COPY_OPTIONS)}, which change only the copy; got {unknown}.")
        configs = [self.cfg.replace(**copy) if copy else self.cfg for copy in copies]  # each checked as a config is
        H = occ.shape[1]
        self._check_history(occ, rel_poses, commands, steps, future_commands)
        for cfg in configs:
            self._check_observed(occ, cfg, agents=agents, ego2global=ego2global, lidar2ego=lidar2ego)
        if future_commands == "ground_truth":
            future = commands[:, H : H + steps]
        else:
            future = commands[:, H - 1 : H].expand(-1, steps, -1)
        if future_poses is not None:
            if tuple(future_poses.shape) != (occ.shape[0], steps, self.pose_dims):
                raise InputError(
                    f"future_poses must be ({occ.shape[0]}, {steps}, {self.pose_dims}), the ego step of every "
                    f"forecast frame, got {tuple(future_poses.shape)}."
                )
            check_ego(future_poses, future, pose_dims=self.pose_dims)  # finite
        observed = self.tokenizer.quantize(occ)
        # OccWorld feeds the observed frames' straight-through vectors z + (e - z), which differ from
        # the codebook's e in the last bits; exact arithmetic does too (occworlds.precision).
        codes = [q.codes for q in observed] if is_exact_arithmetic() else None
        predicted, poses, flow = self.rollout(
            [q.indices for q in observed],
            rel_poses,
            commands[:, :H],
            future,
            codes=codes,
            temperature=temperature,
            top_k=top_k,
            generator=generator,
            future_poses=future_poses,
            use_cache=use_cache,
        )
        decoded = self.tokenizer.decode(predicted).argmax(-1)
        chosen = (poses * future[..., None]).sum(2)  # (B, S, P): each step's mode of its command
        fed = chosen if future_poses is None else future_poses.to(chosen.dtype)  # what the rollout moved by
        into = torch.cat([rel_poses[:, -1:].to(fed.dtype), fed[:, :-1]], 1)  # (B, S, P): into each forecast frame
        # The scales on the finest grid: a coarser code covers many cells and changes more often
        # (docs/design-decisions.md, "What does the forecast keep"); two grids of one size (dynamic and
        # static) must both keep theirs.
        scales = self.tokenizer.scales
        finest = [k for k, scale in enumerate(scales) if scale.grid == scales[-1].grid]
        tokens = [torch.cat([observed[k].indices[:, -1:], predicted[k]], 1) for k in finest]  # [(B, 1 + S, h, w)]
        trajectory = compose_steps(chosen)[..., :2]
        extent = self.forecaster.cfg.grid_extent
        moved = {}  # copy_agents -> (B, S, X, Y, Z): the last frame with its agents moved to each step, once
        forecasts = []
        for cfg in configs:
            occupancy = decoded
            if cfg.voxel_copy:
                last = occ[:, -1]
                if cfg.copy_agents in ("last_step", "forecast") and cfg.copy_agents not in moved:
                    futures = self._agent_futures(cfg.copy_agents, agents, ego2global.cpu(), lidar2ego.cpu())
                    moved[cfg.copy_agents] = move_agents(
                        last.cpu(), futures, steps, self.occupancy, lidar2ego[:, -1].cpu()
                    )
                if cfg.copy_agents == "flow" and "flow" not in moved:  # the last observed frame's flow
                    moved["flow"] = move_by_flow(last, flow[:, 0], steps, self.occupancy)
                if cfg.copy_agents in moved:
                    last = moved[cfg.copy_agents].to(occ.device)
                offset = None  # (B, 2): where the last frame's lidar sits from the ego origin
                if cfg.voxel_copy_origin == "ego":
                    offset = lidar_offset(lidar2ego[:, -1].to(into.dtype))
                movable = movable_classes(self.occupancy, decoded.device) if cfg.voxel_copy_static else None
                occupancy = copy_kept_voxels(last, decoded, tokens, into, extent, offset, movable)
            forecasts.append(Forecast(occupancy, trajectory, poses, future, predicted, flow))
        return forecasts

    def _agent_futures(
        self, how: str, agents: dict[str, torch.Tensor], ego2global: torch.Tensor, lidar2ego: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The last observed frame's agents, on the CPU, with the futures `how` (``copy_agents``) moves them
        along: their last step repeated, or the agent forecaster's forecast from the observed boxes."""
        agents, H = {k: v.cpu() for k, v in agents.items()}, ego2global.shape[1]
        if how == "last_step":
            return observed_steps(agents, H, ego2global, lidar2ego)
        return self.agent_forecaster.forecast(agents, H, ego2global, lidar2ego)

    def _check_observed(self, occ: torch.Tensor, cfg: WorldModelConfig, **given: Any) -> None:
        """Raise unless every observed field a forecast under `cfg` reads is given, its poses finite, one per
        observed frame."""
        B, H = occ.shape[:2]
        needed = _observed_inputs(cfg)
        if missing := [k for k in needed if given[k] is None]:
            options = f"copy_agents={cfg.copy_agents!r}, voxel_copy_origin={cfg.voxel_copy_origin!r}"
            raise InputError(
                f"With {options} the forecast reads the observed frames' {', '.join(needed)}; "
                f"{', '.join(missing)} not given: pass the window's fields of the observed frames (evaluation "
                "does, from model.observed_inputs), or build the model with copy_agents='still' and "
                "voxel_copy_origin='lidar'."
            )
        for name in ("ego2global", "lidar2ego"):
            pose = given[name]
            if name in needed and (pose.shape != (B, H, 4, 4) or not torch.isfinite(pose).all()):
                raise InputError(
                    f"{name} must be finite ({B}, {H}, 4, 4), one pose per observed frame, got {tuple(pose.shape)}."
                )
        if cfg.copy_agents == "last_step" and H < 2:
            raise InputError(f"copy_agents='last_step' reads an agent's step from 2 observed frames, got {H}.")

    @torch.no_grad()
    def rollout(
        self,
        tokens: list[torch.Tensor],
        rel_poses: torch.Tensor,
        commands: torch.Tensor,
        future: torch.Tensor,
        *,
        codes: list[torch.Tensor] | None = None,
        temperature: float = 0.0,
        top_k: int | None = None,
        generator: torch.Generator | None = None,
        future_poses: torch.Tensor | None = None,
        use_cache: bool = True,
    ) -> Rollout:
        """The token-space part of :meth:`forecast`, without its checks: history tokens per scale
        ``[(B, H, h_k, w_k)]``, rel_poses and commands ``(B, H, ...)`` of the history, and the command of
        each future step ``(B, S, 3)`` -> predicted tokens ``[(B, S, h_k, w_k)]``, motions ``(B, S, M, P)``
        and, with a flow head, the flow of every step ``(B, S, C, h, w)``.
        `codes`: the history's code vectors ``[(B, H, D_k, h_k, w_k)]`` (default: the tokens' codebook vectors);
        `future_poses` ``(B, S, P)``: the ego steps fed after each forecast frame (default: the planned ones)."""
        H, steps = rel_poses.shape[1], future.shape[1]
        tokens = list(tokens)
        books = self.tokenizer.codebooks()
        codes = [lookup_codes(t, b) for t, b in zip(tokens, books)] if codes is None else list(codes)
        poses_in, commands_in = rel_poses, commands
        # Static, for every input frame of the rollout: each step has the same shapes, so a compiled
        # forecaster compiles the step once. (At the forecaster's max_frames every length would share
        # the graphs, but every step of a short rollout would attend over frames it never writes.)
        cache = None
        if use_cache and self.forecaster.supports_cache:
            cache = RolloutCache(H + steps - 1, device=rel_poses.device)
        step_poses, step_flows = [], []
        for step in range(steps):
            first = 0 if cache is None else cache.frames  # the frames this pass feeds: first .. newest
            new = [c[:, first:].contiguous() for c in codes]  # contiguous: the same strides at every step
            sampled: dict[int, torch.Tensor] = {}

            def guide(k: int, logits: torch.Tensor, sampled: dict = sampled, new: list = new) -> torch.Tensor:
                # Position t is guided by scale k's codes of frame t+1: known up to the newest frame,
                # forecast (now) for the next one.
                sampled[k] = sample_tokens(logits[:, -1], temperature, top_k, generator)
                return torch.cat([new[k][:, 1:], lookup_codes(sampled[k][:, None], books[k])], 1)

            poses, commands_now = poses_in[:, first:].contiguous(), commands_in[:, first:].contiguous()
            out = self.predict(new, poses, commands_now, guide=guide, cache=cache)
            for k, logits in enumerate(out.logits):  # the finest scale, and any the forecaster did not guide by
                if k not in sampled:
                    sampled[k] = sample_tokens(logits[:, -1], temperature, top_k, generator)
            if self.flow_head is not None:  # (B, 1, C, h, w): the newest frame's flow into the one forecast now
                newest = codes[-1][:, -2:]  # the frame before it stands in where there is none (frame 0)
                step_flows.append(self.flow_head(newest[:, :1], newest[:, -1:], out.logits[-1][:, -1:], books[-1]))
            for k in range(len(tokens)):
                tokens[k] = torch.cat([tokens[k], sampled[k][:, None]], 1)
                codes[k] = torch.cat([codes[k], lookup_codes(sampled[k][:, None], books[k])], 1)
            motion = out.poses[:, -1]  # (B, M, P): frame H+step's motion per mode
            chosen = (motion * future[:, step, :, None]).sum(1)  # the mode of that frame's command
            if future_poses is not None:  # the "GT trajectory" setting
                chosen = future_poses[:, step].to(chosen.dtype)
            poses_in = torch.cat([poses_in, chosen[:, None]], 1)
            commands_in = torch.cat([commands_in, future[:, step : step + 1]], 1)
            step_poses.append(motion)
        flow = torch.cat(step_flows, 1) if step_flows else None
        return Rollout([t[:, H:] for t in tokens], torch.stack(step_poses, 1), flow)

    # ---- input checks -----------------------------------------------------------------------
    def _check_flow(self, occ: torch.Tensor, flow: torch.Tensor | None) -> None:
        """Raise unless a flow head has its target, the window's finite per-voxel flow."""
        if self.flow_head is None:
            return
        if flow is None:
            raise InputError(
                "This model has a flow head (flow_head=true), which learns the window's per-voxel flow: pass "
                "flow= (training reads it from data whose index lists the field), or build it with flow_head=false."
            )
        expected = (*occ.shape, self.flow_head.components)
        if tuple(flow.shape) != expected or not torch.isfinite(flow).all():
            raise InputError(
                f"flow must be finite {expected}, each voxel's motion in m/s, got {tuple(flow.shape)}"
                + ("" if tuple(flow.shape) != expected else " with a non-finite value")
                + "."
            )

    def _check_quantized(self, occ: torch.Tensor, quantized: list[QuantizedScale]) -> None:
        expected = [(*occ.shape[:2], *scale.grid) for scale in self.tokenizer.scales]
        got = [tuple(q.indices.shape) for q in quantized]
        if got != expected:
            raise InputError(
                f"quantized has ids of shapes {got} for occ of (B, T) = {tuple(occ.shape[:2])}: expected "
                f"{expected}, what this tokenizer's quantize(occ) gives."
            )

    def _check_window(self, occ: torch.Tensor, rel_poses: torch.Tensor, commands: torch.Tensor, minimum: int) -> None:
        check_occupancy(occ, num_classes=self.tokenizer.num_classes, expected=self.tokenizer.occupancy)
        if rel_poses.shape[:2] != occ.shape[:2]:
            raise InputError(
                f"occ has (B, T) = {tuple(occ.shape[:2])} but rel_poses has {tuple(rel_poses.shape[:2])}: "
                "one pose per occupancy frame."
            )
        check_ego(rel_poses, commands, frames=occ.shape[1], pose_dims=self.pose_dims)
        if occ.shape[1] < minimum:
            raise InputError(
                f"A training window needs at least {minimum} frames (inputs and next-frame targets), "
                f"got {occ.shape[1]}."
            )
        self.forecaster.check_frames(
            occ.shape[1] - 1, f"A window of {occ.shape[1]} frames gives {occ.shape[1] - 1} inputs, which"
        )

    def _check_history(
        self, occ: torch.Tensor, rel_poses: torch.Tensor, commands: torch.Tensor, steps: int, future_commands: str
    ) -> None:
        check_occupancy(occ, num_classes=self.tokenizer.num_classes, expected=self.tokenizer.occupancy)
        B, H = occ.shape[:2]
        if H < 1 or steps < 1:
            raise InputError(f"forecast needs an observed frame and a step at least, got history {H}, steps {steps}.")
        if rel_poses.shape[:2] != (B, H):
            raise InputError(
                f"rel_poses must be ({B}, {H}, {self.pose_dims}) for the history, got {tuple(rel_poses.shape)}."
            )
        if future_commands not in ("ground_truth", "hold"):
            raise InputError(f"future_commands must be 'ground_truth' or 'hold', got {future_commands!r}.")
        need = H + steps if future_commands == "ground_truth" else H
        if commands.dim() != 3 or commands.shape[0] != B or commands.shape[1] < need:
            hint = " (the history and every future step), or use future_commands='hold'" if need > H else ""
            raise InputError(f"commands must be (B, {need}, 3){hint}, got {tuple(commands.shape)}.")
        check_ego(rel_poses, commands[:, :H], pose_dims=self.pose_dims)
        check_commands(commands[:, :need])
        self.forecaster.check_frames(
            H + steps - 1, f"A history of {H} plus {steps} steps needs {H + steps - 1} inputs, which"
        )
