# Stage 1 of the CPU-scale reproduction (docs/results.md): one tokenizer per row family on the
# synthetic-v1 benchmark. benchmarks/reproduce.py sets `model` (occworld-tiny for the VQ-VAE,
# cascadeocc-tiny for the VQ-VAE-2), `seed` and `out`; its time on 2 CPU cores is in docs/training.md.
#   occworlds data benchmark synthetic-v1
#   occworlds train tokenizer --config recipes/synthetic-v1/tokenizer.yaml --set model=occworld-tiny --set seed=1
stage: tokenizer
model:
  type: cascadeocc-tiny
  tokenizer:
    # Cross-entropy weights (f_max / f) ** 0.5 of the training split's class frequencies, from
    # `occworlds data stats data/synthetic-v1/train`: without them the eight classes under 0.05 % of the
    # voxels stay at IoU 0 (docs/tokenizers.md, "Small classes"). OccWorld weighs all classes alike.
    class_weights: [63.79, 46.12, 108.36, 14.3, 10.97, 46.93, 76.28, 52.23, 208.91, 41.58, 13.46, 3.49, 14.04, 5.29, 4.84, 2.73, 15.53, 1]
data:
  root: data/synthetic-v1/train
  # Frames are tokenized independently: a batch of 8 single frames from 8 random places sees more of
  # the world (and of its rare objects) than 2 windows of 4 consecutive, nearly equal frames.
  window: 1
  draws_per_scene: 40
  cache: data/synthetic-v1/train/.cache
optim:
  lr: 2.0e-3
  weight_decay: 0.01
  warmup_steps: 50
  min_lr: 1.0e-5
  grad_clip: 35
epochs: 12  # 1,440 steps of 8 frames: at 1,200 the VQ-VAE-2 left the traffic cone at IoU 43 (seed 0)
batch_size: 8
log_every: 20
checkpoint_every: 200
out: runs/synthetic-v1/tokenizer
