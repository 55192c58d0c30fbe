# @package _global_
# highway-env standing in for CARLA (continuous [acc, steer], 1000 steps); omega 0.1 (paper's CARLA value).
# CARLA's batch_length_large is unused in the reference code: shortcut windows are the batch sequences.
env:
  name: highway
  benchmark: highway
data:
  window_length: null
