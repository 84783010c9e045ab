# Stage 2 of cascadeocc on Occ3D-nuScenes with OccWorld's hyperparameters (config/train_occworld.py):
# the tokenizer frozen (pass --tokenizer runs/cascadeocc/tokenizer/final), windows of 16 frames (15
# inputs, each predicting the next), 5 random windows per scene per epoch, batch 1 per GPU on 8 GPUs,
# AdamW lr 1e-3 / weight decay 0.01, cosine to 1e-6 per iteration after 50 warm-up iterations,
# gradient clip 35, 200 epochs.
stage: world-model
model: cascadeocc
data:
  root: data/occ3d-nuscenes/train
  window: 16
  draws_per_scene: 5
  val_root: data/occ3d-nuscenes/val
  val_limit: 200
optim:
  lr: 1.0e-3
  weight_decay: 0.01
  warmup_steps: 50
  warmup_lr: 1.0e-6
  min_lr: 1.0e-6
  grad_clip: 35
epochs: 200
batch_size: 1
val_every: 10
checkpoint_every: 2000
out: runs/cascadeocc/world-model
