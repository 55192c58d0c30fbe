# A multi-seed benchmark small enough for a 2-core CPU: VeoRL and offline DreamerV2 on Meta-World handle-press from
# 32 px frames, 3 seeds, preset=cpu_bench (1000 BAN / 2000 world-model / 500 policy updates, 10 evaluation
# episodes before the first policy update and every 100 after), 200 medium target episodes, 300 source clips.
#   veorl benchmark cpu_small --workers 2          # -> benchmarks/results/cpu_small/
# The sizes and the task were chosen on the tuning seed of configs/protocol/cpu_small_tuning.yaml (same datasets
# and settings, seed 100), never on these seeds' evaluations: benchmarks/results/cpu_small_tuning/tuning_notes.md.
# Handle-press replaced drawer-open (benchmarks/results/cpu_small_drawer_open/), on which neither method learned
# at this size: the actors exploited the world model and ended below a zero-action policy.
name: cpu_small
algorithms:
  veorl: [algorithm=veorl]
  dreamerv2: [algorithm=dreamerv2]
tasks:
  handle-press:
    env: metaworld_handle_press
    target: [env=metaworld/handle-press, recipe=medium, episodes=200, workers=2, image_size=32]
    source: [benchmark=metaworld, clips=300, workers=2, image_size=32]
seeds: [0, 1, 2]
common: [preset=cpu_bench, env.image_size=32]
data_root: data/protocol/cpu_small_32px
eval_seeds_note: >-
  Each run evaluates its final policy on eval.episodes episodes (10 with preset=cpu_bench) of an env seeded with
  the training seed + 10000, so the evaluation episodes differ between seeds but are the same for every algorithm
  with the same seed. The datasets (collect seed 0, source seed 0) are shared by all runs of a task.
