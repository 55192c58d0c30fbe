# @package _global_
# The benchmark's CPU size (configs/protocol/cpu_small.yaml, with env.image_size=32 there): the small model,
# batch 16 x 32 with 64-frame shortcut windows, 1000 BAN / 2000 world-model / 500 policy updates, 10 evaluation
# episodes before the first policy update and every 100 after. Chosen on the tuning seed only
# (configs/protocol/cpu_small_tuning.yaml, seed 100; benchmarks/results/cpu_small_tuning*):
# - round 1 (64 px, 100 target episodes, 1500 policy updates): VeoRL 77 min, DreamerV2 42 min per run, 2 at a
#   time; success 0.00 for both, returns 360-382, below a zero-action policy (611).
# - round 2 (32 px, 200 episodes as in the paper; 0.25 s per DreamerV2 world-model update instead of 0.77):
#   DreamerV2 returns 590 (untrained actor), 355 after 250 to 1000 policy updates, 364 and 369 after 1250 and
#   1500: the actor's entropy collapses within 100-200 updates onto saturated actions the model overrates (its
#   return for those episodes: 550 up to 1000 updates, then 2038 and 2772 as the exploitation grows). The real
#   return is flat from 250 updates on, so 500 policy updates show it at a third of the cost, with evaluations
#   every 100 updates; the later growth of the model's over-estimate is not covered.
# - round 4 (these sizes, handle-press instead of drawer-open): DreamerV2's real return 59 (untrained actor), 13
#   to 20 up to 300 updates, then 1001 (success 0.2) at 400 and 1932 (success 0.4) at 500, with the world model's
#   return for the same episodes close to the real one (1860): learning without exploitation. So cpu_small runs
#   handle-press at these sizes.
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
  policy_updates: 500
algorithm:
  world_model:
    # the committed benchmarks/results/cpu_small* were measured with a stage-2 MMD (the default before it became
    # the paper's BAN-stage-only MMD, mmd_form=none); kept so that the protocol reproduces them
    mmd_form: shortcut
  behavior:
    slow_interval: 100
    # the committed benchmarks/results/cpu_small* were measured with this horizon (15 steps = 16 states, the
    # default before it became the paper's L = 15 states, horizon 14); kept so that the protocol reproduces them
    horizon: 15
optim:
  model_lr: 6.0e-4
  actor_lr: 1.0e-4
  value_lr: 1.0e-4
eval:
  episodes: 10
  interval: 100
  at_start: true
  record: 2
logger:
  interval: 25
checkpoint:
  interval: 250
