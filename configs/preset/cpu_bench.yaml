# @package _global_
# The benchmark's CPU size (configs/protocol/cpu_small.yaml): the small model, batch 16 x 32 with 64-frame
# shortcut windows, 1000 BAN / 2000 world-model / 1500 policy updates, 10 evaluation episodes every 500 policy
# updates. Measured on the tuning seed (2 runs at a time, 1 thread each): VeoRL 77 min, DreamerV2 42 min, and
# neither learned drawer-open (success 0.00); a first candidate, not the final cpu_small size.
defaults:
  - override /model: small
data:
  batch_size: 16
  batch_length: 32
  source_length: 25
  window_length: 64
schedule:
  ban_updates: 1000
  world_model_updates: 2000
  policy_updates: 1500
algorithm:
  behavior:
    slow_interval: 100
optim:
  model_lr: 6.0e-4
  actor_lr: 1.0e-4
  value_lr: 1.0e-4
eval:
  episodes: 10
  interval: 250
  at_start: true
  record: 2
logger:
  interval: 25
checkpoint:
  interval: 250
