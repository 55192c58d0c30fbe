# @package _global_
# The synthetic-world mechanism benchmark's size (configs/protocol/mechanism_small.yaml): the tiny `mechanism`
# model at 32 px, batch 16 x 32, 300 BAN / 600 world-model / 300 policy updates, 20 evaluation episodes before the
# first policy update and every 100 after. BAN labels cached once at the stage hand-over (no drift, no labelling
# pass), the BAN's plan-prior image term on, no stage-1 MMD (variant (e) of benchmarks/results/ban_variants.txt). Sizes chosen on
# the tuning seed only (configs/protocol/mechanism_small_tuning.yaml, seed 100).
defaults:
  - override /model: mechanism
env:
  image_size: 32
data:
  batch_size: 16
  batch_length: 32
  source_length: 32
schedule:
  ban_updates: 300
  world_model_updates: 600
  policy_updates: 300
algorithm:
  ban:
    prior_image_weight: 1.0
    # no stage-1 MMD: on the tuning seed the linear MMD collapsed the shared encoder at every weight tried
    # (5: 2 codes in use, perplexity 1.04; 0.5: 2 codes, 1.04; 0.1: 6 codes, 1.94; 0: 7 codes, 3.80, NMI with the
    # action clusters 0.040; benchmarks/results/mechanism_small_tuning/tuning_notes.md)
    mmd_weight: 0.0
  world_model:
    cached_labels: true
  # the BAN gate after stage 1, with the bounds chosen on this protocol's tuning seed (configs/algorithm/veorl.yaml).
  # On since round 3 of the tuning notes: the committed benchmarks/results/mechanism_small (and _aligned) ran
  # without it, and their notes say which of their runs it would have stopped
  ban_gate:
    enabled: true
  behavior:
    slow_interval: 50
optim:
  model_lr: 6.0e-4
  actor_lr: 1.0e-4
  value_lr: 1.0e-4
eval:
  episodes: 20
  interval: 100
  at_start: true
  record: 2
logger:
  interval: 25
checkpoint:
  interval: 300
