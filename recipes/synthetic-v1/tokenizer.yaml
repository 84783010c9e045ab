# Stage 1 of the CPU-scale reproduction (docs/results.md): one tokenizer per row family on the
# synthetic-v1 benchmark. benchmarks/reproduce.py sets `model` (occworld-tiny for the VQ-VAE,
# cascadeocc-tiny for the VQ-VAE-2), `seed` and `out`; ~10 min each on 2 CPU cores.
#   occworlds data benchmark synthetic-v1
#   occworlds train tokenizer --config recipes/synthetic-v1/tokenizer.yaml --set model=occworld-tiny --set seed=1
stage: tokenizer
model: cascadeocc-tiny
data:
  root: data/synthetic-v1/train
  window: 4
  draws_per_scene: 5
  cache: data/synthetic-v1/train/.cache
optim:
  lr: 2.0e-3
  weight_decay: 0.01
  warmup_steps: 50
  min_lr: 1.0e-5
  grad_clip: 35
epochs: 20
batch_size: 2
log_every: 20
checkpoint_every: 200
out: runs/synthetic-v1/tokenizer
