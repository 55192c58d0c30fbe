# @package _global_
# The paper's scale (for a GPU): paper model sizes, the reference code's 40k / 40k / 50k updates, batch 16 x 50
# with 200-frame shortcut windows, 50 evaluation episodes every 3000 policy updates.
defaults:
  - override /model: paper
device: cuda
threads: null
data:
  batch_size: 16
  batch_length: 50
  window_length: 200
schedule:
  ban_updates: 40000
  world_model_updates: 40000
  policy_updates: 50000
eval:
  episodes: 50
  interval: 3000
