# @package _global_
# A CPU run of a few minutes (the README demo): the small model, batch 8 x 32 with 48-frame shortcut windows,
# 200 updates per stage, 10 evaluation episodes (50 take about 4 minutes of rendering on 2 cores).
defaults:
  - override /model: small
data:
  batch_size: 8
  batch_length: 32
  source_length: 25
  window_length: 48
schedule:
  ban_updates: 200
  world_model_updates: 200
  policy_updates: 200
algorithm:
  behavior:
    slow_interval: 50
optim:
  model_lr: 1.0e-3
  actor_lr: 3.0e-4
  value_lr: 3.0e-4
eval:
  episodes: 10
  interval: 100
  record: 2
logger:
  interval: 10
checkpoint:
  interval: 100
