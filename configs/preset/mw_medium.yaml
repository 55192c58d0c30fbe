# @package _global_
# The mw_medium protocol's size (configs/protocol/mw_medium.yaml): cpu_bench's model and batch at the paper's
# 64 px, with 5x / 5x / 10x cpu_bench's updates: the small model, batch 16 x 32 with 64-frame shortcut windows,
# 5000 BAN / 10000 world-model / 5000 policy updates (a quarter of the paper's 40k world-model and a tenth of its
# 50k policy updates; the BAN at cpu_bench's 1:2 ratio to the world model, not the paper's 1:1: 5000 x 16 x 32
# pairs are about 25 passes over the 100k target transitions, and 5000 more would add ~2 h to each VeoRL run),
# 20 evaluation episodes before the first policy update and every 500 after. The paper's forms throughout (no
# stage-2 MMD, horizon 14, its learning rates): unlike cpu_bench, it has no committed results to reproduce.
# NOT yet chosen on the tuning seed (configs/protocol/mw_medium_tuning.yaml, seed 100): neither has been run.
# The small model, not the paper's: at these update counts its runs take 5.7-8.5 h (VeoRL) and 3.3-5.4 h (DreamerV2)
# on the 2-core CPU, 2 at a time (benchmarks/results/mw_medium_cost.txt), while the paper model's updates (batch
# 16 x 50, 2 threads) take 3-5x as long as these; and in cpu_small, DreamerV2 with the small model learned
# handle-press a little, its world model's return close to the real one: capacity is not the first suspect.
defaults:
  - override /model: small
env:
  image_size: 64
data:
  batch_size: 16
  batch_length: 32
  source_length: 25
  window_length: 64
schedule:
  ban_updates: 5000
  world_model_updates: 10000
  policy_updates: 5000
eval:
  episodes: 20
  interval: 500
  at_start: true
  record: 2
logger:
  interval: 50
checkpoint:
  interval: 1000
