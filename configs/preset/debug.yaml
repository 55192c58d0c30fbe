# @package _global_
# Tiny everything, for tests and smoke runs: 32 px frames, a few updates per stage, 2 short eval episodes.
defaults:
  - override /model: debug
env:
  image_size: 32
threads: 1
data:
  batch_size: 2
  batch_length: 8
  source_length: 6
  window_length: 12
schedule:
  ban_updates: 4
  world_model_updates: 4
  policy_updates: 4
  rounds: 2
algorithm:
  behavior:
    horizon: 3
    slow_interval: 2
eval:
  episodes: 2
  interval: 2
  record: 1
  max_steps: 20
logger:
  interval: 2
  progress: false
checkpoint:
  interval: 3
