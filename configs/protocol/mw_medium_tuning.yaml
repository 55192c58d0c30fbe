# TUNING seed of the mw_medium protocol: the same algorithms, task, datasets and settings, seed 100 (evaluation
# env seed 10100). The sizes of mw_medium (and of preset=mw_medium) are to be chosen here and only here:
#   veorl benchmark mw_medium_tuning --workers 2   # -> benchmarks/results/mw_medium_tuning/
# NOT RUN YET: the sizes in preset=mw_medium are NOT yet chosen on this seed (see configs/protocol/mw_medium.yaml).
name: mw_medium_tuning
algorithms:
  veorl: [algorithm=veorl]
  dreamerv2: [algorithm=dreamerv2]
tasks:
  handle-press:
    env: metaworld_handle_press
    target: [env=metaworld/handle-press, recipe=medium, episodes=200, workers=2, image_size=64]
    source: [benchmark=metaworld, clips=500, workers=2, image_size=64]
seeds: [100]
common: [preset=mw_medium]
data_root: data/protocol/mw_medium_64px
eval_seeds_note: >-
  Each run evaluates its policy on eval.episodes episodes (20 with preset=mw_medium) of an env seeded with the
  training seed + 10000, so the evaluation episodes differ between seeds but are the same for every algorithm with
  the same seed. The datasets (collect seed 0, source seed 0) are shared by all runs of a task.
