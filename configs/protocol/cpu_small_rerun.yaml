# cpu_small again, VeoRL with today's defaults: the same task, datasets, sizes and seeds as
# configs/protocol/cpu_small.yaml, but without the stage-2 MMD that preset=cpu_bench keeps to reproduce the
# committed cpu_small (algorithm.world_model.mmd_form=none: MMD in the BAN stage only, the paper's Algorithm 1;
# the default since cpu_small ran). Offline DreamerV2 has no MMD, so its cpu_small runs are the comparison
# (benchmarks/results/cpu_small/); the horizon stays the one both were measured with (preset=cpu_bench).
#   veorl benchmark cpu_small_rerun --workers 2      # -> benchmarks/results/cpu_small_rerun/
name: cpu_small_rerun
algorithms:
  veorl: [algorithm=veorl, algorithm.world_model.mmd_form=none]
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
  with the same seed (here and in cpu_small). The datasets (collect seed 0, source seed 0) are shared by all runs
  of a task and are the ones of cpu_small (built again from the same seeds).
