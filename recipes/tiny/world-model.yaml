# Stage 2 at CPU size: cascadeocc-tiny on the same synthetic world, its tokenizer frozen; this recipe
# trained the zoo's bundled cascadeocc-tiny.synthetic. Windows of 16 frames as OccWorld's, so that
# every position a 5 + 6 frame rollout reaches was seen in training.
#   occworlds train world-model --config recipes/tiny/world-model.yaml --tokenizer runs/tiny/tokenizer/final
stage: world-model
model: cascadeocc-tiny
data:
  root: data/synthetic-64
  window: 16
  draws_per_scene: 5
  cache: data/synthetic-64/.cache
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
out: runs/tiny/world-model
