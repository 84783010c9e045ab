# Stage 2 of the CPU-scale reproduction (docs/results.md): each ablation row on its own tokenizer
# (the same seed's), windows of 16 frames as OccWorld's. benchmarks/reproduce.py sets `model` (one
# of the four -tiny presets), `seed`, `out` and the tokenizer; 5-15 min each on 2 CPU cores.
#   occworlds train world-model --config recipes/synthetic-v1/world-model.yaml \
#     --set model=occworld-tiny --tokenizer runs/synthetic-v1/seed-0/tokenizer-vqvae/final
stage: world-model
model: cascadeocc-tiny
data:
  root: data/synthetic-v1/train
  window: 16
  draws_per_scene: 5
  cache: data/synthetic-v1/train/.cache
optim:
  lr: 1.0e-3
  weight_decay: 0.01
  warmup_steps: 50
  min_lr: 1.0e-5
  grad_clip: 35
epochs: 10
batch_size: 1
log_every: 20
checkpoint_every: 200
out: runs/synthetic-v1/world-model
