# Stage 2 of the CPU-scale reproduction (docs/results.md): each ablation row on its own tokenizer
# (the same seed's), on windows of 11 frames: OccWorld's evaluation window (5 observed, 6 forecast).
# benchmarks/reproduce.py sets `model.type` (one of the four -tiny presets), `seed`, `out` and the
# tokenizer; the time on 2 CPU cores is in docs/training.md (`python benchmarks/recipes.py`).
#   occworlds train world-model --config recipes/synthetic-v1/world-model.yaml \
#     --set model.type=occworld-tiny --tokenizer runs/synthetic-v1/seed-0/tokenizer-vqvae/final
stage: world-model
model:
  type: cascadeocc-tiny
  # Our options, the same for all four rows (docs/design-decisions.md, "World-model options of ours"):
  # without them no row learns in minutes to forecast better than copying (docs/results.md).
  copy_prior: true  # the code one frame earlier at the same place starts with a learned bonus
  motion_prior: true  # the planner starts from constant velocity
  ego_history: 4  # ... and an MLP over the ego's last 4 steps and its command corrects it
  plan_loss: steps  # each planned step's own L1 error, not OccWorld's error of the summed steps
  yaw_loss_metres: 1.0  # a turn error of 1 rad counts as 1 m of step error
  voxel_copy: true  # the forecast copies the voxels of the tokens it keeps instead of decoding them
  forecaster:
    motion_compensation: true  # queries read their frame moved into the next frame's grid
    ego_conditioning: true  # the scene queries see the ego step and the command
    ego_yaw: true  # the ego step carries its turn: motion compensation and the plan rotate
data:
  root: data/synthetic-v1/train
  window: 11
  draws_per_scene: 5
  cache: data/synthetic-v1/train/.cache
optim:
  lr: 2.0e-3
  weight_decay: 0.01
  warmup_steps: 50
  min_lr: 1.0e-5
  grad_clip: 35
epochs: 6  # 720 steps of one window
batch_size: 1
# The frozen tokenizer's tokens of the 960 training frames stay in memory (0.3 GiB for cascadeocc-tiny):
# quantizing every window again was 15 % of a step (docs/performance.md).
token_cache_gib: 1
log_every: 20
checkpoint_every: 200
out: runs/synthetic-v1/world-model
