# Stage 1 at CPU size: cascadeocc-tiny's VQ-VAE-2 on the synthetic world; this recipe trained the
# zoo's bundled cascadeocc-tiny.synthetic (see model_zoo/README.md).
#   occworlds data synth --scenes 24 --grid 64 64 8 --out data/synthetic-64
#   occworlds train tokenizer --config recipes/tiny/tokenizer.yaml
# Any field can be changed on the command line: --set model=occworld-tiny --set epochs=5
stage: tokenizer
model: cascadeocc-tiny
data:
  root: data/synthetic-64
  window: 4
  draws_per_scene: 5
  cache: data/synthetic-64/.cache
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
out: runs/tiny/tokenizer
