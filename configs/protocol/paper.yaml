# The paper's Meta-World benchmark: VeoRL and DreamerV2 on six tasks, 3 seeds, the paper preset (GPU), 200
# medium-quality episodes per task and 500 out-of-domain source clips (shared by the six tasks).
#   veorl benchmark paper --workers 1              # -> benchmarks/results/paper/
# Expected wall time per run: NOT measured on a GPU yet (none was available). On the 2-core CPU the measured
# paper-size updates (benchmarks/results/world_model_update.txt, behavior_update.txt) are 2.5 s (BAN), 5.9 s (world
# model) and 0.88 s (policy), i.e. about 105 hours per VeoRL run. On a GPU, an estimate: the 221 / 518 / 138 GFLOP
# per update bound it below by ~15 min of updates at 50 TFLOP/s; the sequential RSSM loops (50 + 15 steps) make
# the updates latency-bound, roughly 10-20 ms each, i.e. 25-45 min for 130k updates, plus 17 evaluations of 50
# episodes x 500 steps rendered on the CPU (~10 ms per step: about 70 min). So about 1.5-2 hours per run, 36 runs.
name: paper
algorithms:
  veorl: [algorithm=veorl]
  dreamerv2: [algorithm=dreamerv2]
tasks:
  button-press:
    env: metaworld_button_press
    target: [env=metaworld/button-press, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
  drawer-open:
    env: metaworld_drawer_open
    target: [env=metaworld/drawer-open, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
  handle-pull:
    env: metaworld_handle_pull
    target: [env=metaworld/handle-pull, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
  handle-press:
    env: metaworld_handle_press
    target: [env=metaworld/handle-press, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
  plate-slide:
    env: metaworld_plate_slide
    target: [env=metaworld/plate-slide, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
  coffee-push:
    env: metaworld_coffee_push
    target: [env=metaworld/coffee-push, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
seeds: [0, 1, 2]
common: [preset=paper]
data_root: data/protocol/paper
eval_seeds_note: >-
  Each run evaluates its final policy on 50 episodes (preset=paper) of an env seeded with the training seed +
  10000, so the evaluation episodes differ between seeds but are the same for every algorithm with the same seed.
  Each task's dataset (collect seed 0) and the source clip set (source seed 0) are shared by all its runs.
