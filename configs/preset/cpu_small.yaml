# @package _global_
# A CPU run of a few minutes (the README demo): the small model, batch 16 x 32 with 64-frame shortcut windows,
# a few hundred updates per stage, 10 evaluation episodes (50 take about 4 minutes of rendering here).
defaults:
  - override /model: small
data:
  batch_size: 16
  batch_length: 32
  source_length: 25
  window_length: 64
schedule:
  ban_updates: 300
  world_model_updates: 300
  policy_updates: 300
algorithm:
  behavior:
    slow_interval: 50
optim:
  model_lr: 1.0e-3
  actor_lr: 3.0e-4
  value_lr: 3.0e-4
eval:
  episodes: 10
  interval: 150
  record: 2
logger:
  interval: 10
checkpoint:
  interval: 100
