"""A world model's config: the specs of its parts, its loss and options, and the presets it expands.

A model spec names a preset (``{"type": "cascadeocc", ...}``) or the composition itself
(``{"type": "world-model", ...}``, every part given). :meth:`WorldModelConfig.from_spec` merges the
preset, the spec's fields and the overrides, in that order, so ``occworlds.build("model", spec)``
and ``build_model(spec)`` build the same model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from .._utils import deep_merge
from ..config import Config, ConfigError
from ..registry import base_of, component_entry, lookup

__all__ = ["PARTS", "WORLD_MODEL_TYPE", "WorldModelConfig"]

PARTS = ("tokenizer", "forecaster")  # the parts of a model config, each named by its registry kind
WORLD_MODEL_TYPE = "world-model"  # WorldModel's registered name: the composition itself, every part given


@dataclass(kw_only=True)
class WorldModelConfig(Config):
    """A world model: its tokenizer and forecaster specs, the stage-2 loss, and the options of ours and the paper's."""

    tokenizer: str | dict  # tokenizer spec
    forecaster: str | dict  # forecaster spec (its token scales come from the tokenizer)
    preset: str | None = None  # provenance, not architecture: the preset these fields were merged over
    pose_loss_weight: float = 0.1  # OccWorld: 1.0 x code cross-entropy + 0.1 x PlanRegLossLidar
    # With the forecaster's ego_yaw (ours): a turn error in the planning loss counts as the metres it
    # moves a point this far away (a quarter of an 80 m grid's width; 60 m trains the same with OccWorld's
    # loss; with the step loss the synthetic-v1 recipe counts 1 m: docs/results.md).
    yaw_loss_metres: float = 20.0
    # OccWorld's planning loss (PlanRegLossLidar: the L2 distance of the summed steps), or ours: the L1
    # error of each step on its own (models.losses.plan_step_loss), which trains the planner's dynamics.
    plan_loss: Literal["occworld", "steps"] = "occworld"
    token_loss_weights: tuple[float, ...] | None = None  # per scale, coarse first; None: 1 each
    soft_labels: bool = False  # soft code targets from the tokenizer's features (RQ-Transformer)
    soft_label_temperature: float = 1.0  # tau of softmax(-||f - e_j||^2 / (tau * codebook spacing))
    guidance_source: Literal["ground_truth", "prediction"] = "ground_truth"  # what guides finer scales in training
    # Exposure bias (Bengio et al. 2015, scheduled sampling): the probability that an input token of
    # frames 1..T-1 is the model's own prediction of it (a first pass without gradient), not the truth.
    scheduled_sampling: float = 0.0
    # Ours, off in OccWorld and CascadeOcc: a copy prior. At each position the code that was at the
    # same place one frame earlier (moved by the ego step when the forecaster compensates motion) gets
    # copy_prior_gain added to its logit, the gain learned per scale (8: about 85 % on the copy out of
    # 512 codes before training). The forecaster then learns what changes rather than the whole scene,
    # and the rare codes of small objects are kept from the first step (docs/design-decisions.md).
    copy_prior: bool = False
    copy_prior_gain: float = 8.0
    # Ours, off in OccWorld: the motion predicted for frame t+1 is frame t's motion plus what the pose
    # decoder outputs, so an untrained planner drives at constant velocity rather than anywhere.
    motion_prior: bool = False
    # Ours, off in OccWorld: every mode's planned step also gets a correction from an MLP over the ego's
    # last ego_history steps and its command (occworlds.models.ego_planner); 0: none.
    ego_history: int = 0
    # Ours, off in OccWorld: where a forecast token is the previous frame's token moved by the ego step
    # (on the finest token grid, nearest token), the forecast copies the voxels under it, moved by the ego steps
    # to the nearest voxel, instead of decoding the token: what the forecast does not change skips the
    # tokenizer's round trip and whole-token moves (copy_kept_voxels; docs/results.md, "Voxel copy").
    voxel_copy: bool = False
    # Ours: which origin's motion the voxel copy moves the ego-centred grid by. "lidar": the ego steps as
    # they are, the lidar's (OccWorld's rel_poses), which on a turn misplace the grid by (R - I) x the
    # lidar's offset from the ego origin (0.19 m at a 0.2 rad step with nuScenes' 0.94 m); "ego": the
    # ego origin's, from the observed lidar2ego (observed_inputs). The tokens are still compared as the
    # forecaster moves them. "lidar" is what the committed tables were measured with (docs/results.md).
    voxel_copy_origin: Literal["lidar", "ego"] = "lidar"
    # Ours: with voxel_copy, whether the tokens the forecast changes keep the static world as observed. On:
    # every voxel takes the class of the last observed frame moved into its frame (its agents moved as
    # copy_agents says), except where that or the decoding gives a movable class, which the decoding
    # decides: the scene forecast adds and moves the agents, and the static world skips the tokenizer's
    # round trip even where a car drove over it; cells coming into view repeat the grid's edge, as the
    # copy does. Off (the recipes): a changed token is decoded whole.
    voxel_copy_static: bool = False
    # Ours, off in OccWorld: what the voxel copy does with the other agents' voxels. "still": they are
    # copied where they were, as the static world is; "last_step": each agent's voxels are first moved
    # at the step its box was last seen making (models.agent_motion, the past-motion reference's
    # agents), so a kept token carries its agent forward. Reads the observed frames' boxes
    # (observed_inputs); only the occupancy changes, so a trained model can be switched over. "flow": the
    # movable classes' voxels carried at the flow head's flow of the last observed frame (flow_head), no boxes.
    # "forecast": each agent moved along the agent forecaster's forecast from the same boxes (agent_forecaster).
    copy_agents: Literal["still", "last_step", "flow", "forecast"] = "still"
    # Ours, off in OccWorld and CascadeOcc: the other agents forecast from their boxes. A small MLP reads
    # each agent's last agent_history observed steps (matched through the observed frames' boxes), its
    # class and size, and corrects its last step repeated into its next 6, agent_modes ways, each scored
    # (models.agent_forecaster); the likeliest mode is the forecast. Fitted on the training split's boxes
    # before stage 2 (the recipe's agent_steps, occworlds.train.agent_fit), then frozen.
    agent_forecaster: bool = False
    agent_history: int = 4
    agent_modes: int = 3
    # Ours, off in OccWorld and CascadeOcc: flow as a second training target. A small head reads frame t's
    # per-token flow (m/s, the data's per-voxel `flow` field: how frame t moves into frame t+1) from the
    # finest codes of frames t-1 and t and the forecaster's prediction of frame t+1 (models.flow_head);
    # its squared error, weighted by flow_loss_weight, reaches the forecaster through that prediction; a
    # forecast returns the flow it predicts. Training then reads the data's flow (its index must list
    # the field: synthetic-v1, OpenOcc).
    flow_head: bool = False
    flow_loss_weight: float = 0.1  # a token's error of 1 m/s counts as 0.1 nat of code cross-entropy
    flow_head_channels: int = 64

    nested_specs: ClassVar[dict[str, str]] = {"tokenizer": "tokenizer", "forecaster": "forecaster"}

    def __post_init__(self) -> None:
        if self.soft_label_temperature <= 0:
            raise ConfigError(f"soft_label_temperature must be > 0, got {self.soft_label_temperature}.")
        if self.ego_history < 0:
            raise ConfigError(f"ego_history is a number of past ego steps, >= 0 (0: off), got {self.ego_history}.")
        if self.voxel_copy_origin != "lidar" and not self.voxel_copy:
            raise ConfigError(
                f"voxel_copy_origin={self.voxel_copy_origin!r} says how voxel_copy moves the copied voxels: set "
                "voxel_copy=true too, or leave voxel_copy_origin='lidar'."
            )
        if self.voxel_copy_static and not self.voxel_copy:
            raise ConfigError(
                "voxel_copy_static=true keeps the observed static world in the tokens voxel_copy does not copy: "
                "set voxel_copy=true too, or voxel_copy_static=false."
            )
        if self.copy_agents != "still" and not self.voxel_copy:
            raise ConfigError(
                f"copy_agents={self.copy_agents!r} moves the agents of the voxels that voxel_copy copies: "
                "set voxel_copy=true too, or copy_agents='still'."
            )
        if self.flow_loss_weight < 0 or self.flow_head_channels < 1:
            raise ConfigError(
                f"flow_loss_weight must be >= 0 and flow_head_channels >= 1, got {self.flow_loss_weight} and "
                f"{self.flow_head_channels}."
            )
        if self.copy_agents == "forecast" and not self.agent_forecaster:
            raise ConfigError(
                "copy_agents='forecast' moves the agents along the agent forecaster's forecast: train with "
                "agent_forecaster=true, or use copy_agents='last_step' (their boxes' last step) or 'still'."
            )
        if self.agent_history < 1 or self.agent_modes < 1:
            raise ConfigError(
                f"agent_history (observed steps) and agent_modes (forecasts per agent) must be >= 1; got "
                f"{self.agent_history} and {self.agent_modes}."
            )
        if self.copy_agents == "flow" and not self.flow_head:
            raise ConfigError(
                "copy_agents='flow' carries the agents at the flow head's flow: train with flow_head=true, or "
                "use copy_agents='last_step' (their boxes' last step) or 'still'."
            )
        if not 0.0 <= self.scheduled_sampling <= 1.0:
            raise ConfigError(f"scheduled_sampling is a probability in [0, 1], got {self.scheduled_sampling}.")

    @classmethod
    def from_spec(cls, name: str, fields: Mapping[str, Any], *, owner: str = "") -> WorldModelConfig:
        """The config of the model named `name` with `fields` merged over it: a preset is expanded (and
        recorded as ``preset``); a registered class (``world-model``) takes the fields as they are."""
        preset = component_entry("model", name).obj
        if not isinstance(preset, type):  # a preset, not a class (WorldModel, or a plugin's subclass of it)
            fields = {**_over_preset(preset(), fields, size=getattr(preset, "size", None)), "preset": name}
        return cls.from_dict(fields, owner=owner or f"model {name!r}")


def _over_preset(preset: Mapping[str, Any], fields: Mapping[str, Any], size: str | None = None) -> dict[str, Any]:
    """`fields` merged over a preset's config (a part named by its type alone is that part, merged too).

    A part given another ``type`` replaces the preset's but keeps the preset's values of the fields that
    every part of its kind has (its base config: a tokenizer's ``grid_size`` and ``quantizer``, a
    forecaster's ``grid_extent`` and ``mixer``, ...), which mean the same in every family; at a sized
    preset (``-tiny``), the new family's own size of that name comes too, when it declares one
    (``Component.sizes``). So ``build_model("occworld-tiny", tokenizer="mypkg:tok")`` builds mypkg's
    tokenizer at its tiny size on the 64 x 64 x 8 grid.
    """
    fields = {k: {"type": v} if k in PARTS and isinstance(v, str) else v for k, v in fields.items()}
    for part in PARTS:  # older spellings become today's before they meet the preset's (Config.upgrade)
        given = fields.get(part)
        if isinstance(given, Mapping):
            name = given.get("type") or preset.get(part, {}).get("type")
            if name is not None:
                fields[part] = lookup(part, name).Config.upgrade(dict(given))
    merged = deep_merge(preset, fields)
    for part in PARTS:
        old, new = preset.get(part), fields.get(part)
        if isinstance(old, Mapping) and isinstance(new, Mapping) and new.get("type", old["type"]) != old["type"]:
            shared = {f.name for f in dataclasses.fields(base_of(part).Config)}
            family = lookup(part, new["type"]).sizes.get(size, {}) if size else {}
            merged[part] = deep_merge(deep_merge({k: v for k, v in old.items() if k in shared}, family), new)
    return merged
