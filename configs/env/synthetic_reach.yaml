# @package _global_
# synthetic/reach: the procedural video world (veorl_torchrl/envs/synthetic.py), no simulator. An orange square
# moves by 2-d velocity actions toward a green goal on navy; reward -||p - goal|| / image_size per step, success
# within 0.05 image sizes of the goal, 50 steps per episode (the expert needs at most ~12, random succeeds ~4%).
# Source clips: veorl make_source benchmark=synthetic (a yellow disc on khaki, goal-seeking expert), or
# scenes=control (the same look, random actions).
env:
  name: synthetic/reach
  benchmark: synthetic
data:
  # 50-step episodes have 51 frames, too short for 200-frame shortcut windows: as for highway and Crafter, the
  # shortcut sequences are refined from the target batch itself (batch_length 50 fits an episode).
  window_length: null
