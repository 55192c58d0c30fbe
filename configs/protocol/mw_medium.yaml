# The smallest Meta-World protocol meant to convince: VeoRL and offline DreamerV2 on handle-press from the
# paper's 64 px frames and its dataset size (200 medium target episodes), 500 source clips, 5 seeds,
# preset=mw_medium (the small model, batch 16 x 32, 5000 BAN / 10000 world-model / 5000 policy updates, 20
# evaluation episodes before the first policy update and every 500 after).
#   veorl benchmark mw_medium --workers 2          # -> benchmarks/results/mw_medium/
# NOT RUN YET, and its sizes are NOT yet chosen on the tuning seed: configs/protocol/mw_medium_tuning.yaml (the
# same datasets and settings, seed 100) has not been run either. They are cpu_small's model and batch at 64 px
# with 5x / 5x / 10x its updates, argued from cpu_small's results, not measured to suffice.
# Expected wall time (benchmarks/results/mw_medium_cost.txt: per-update times measured on the 2-core CPU, 1 thread
# per run, 2 runs at a time, projected): 5.7-8.5 h per VeoRL run, 3.3-5.4 h per DreamerV2 run, 24-36 h for the
# 10 runs plus ~0.3 h of datasets. On a GPU, an ESTIMATE from FLOP and op counts (none was available): 0.7-1.7 h
# and 0.65-1.0 h per run (evaluation rendering on the CPU included), 7-14 h one run at a time.
# One task: a second would double the CPU time; handle-press is the task on which cpu_small's baseline learned.
name: mw_medium
algorithms:
  veorl: [algorithm=veorl]
  dreamerv2: [algorithm=dreamerv2]
tasks:
  handle-press:
    env: metaworld_handle_press
    target: [env=metaworld/handle-press, recipe=medium, episodes=200, workers=2, image_size=64]
    source: [benchmark=metaworld, clips=500, workers=2, image_size=64]
seeds: [0, 1, 2, 3, 4]
common: [preset=mw_medium]
data_root: data/protocol/mw_medium_64px
eval_seeds_note: >-
  Each run evaluates its policy on eval.episodes episodes (20 with preset=mw_medium) of an env seeded with the
  training seed + 10000, so the evaluation episodes differ between seeds but are the same for every algorithm with
  the same seed. The datasets (collect seed 0, source seed 0) are shared by all runs of a task.
