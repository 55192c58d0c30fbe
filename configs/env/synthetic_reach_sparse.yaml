# @package _global_
# synthetic/reach-sparse: synthetic/reach (veorl_torchrl/envs/synthetic.py) with reward 1 at a success step (within
# 0.05 image sizes of the goal) and 0 elsewhere. Random target data rarely shows that reward; source videos of the
# goal-seeking expert show the behaviour that earns it, without actions or rewards. 50 steps per episode.
# Source clips: veorl make_source benchmark=synthetic (a yellow disc on khaki, goal-seeking expert), or
# scenes=control (the same look, random actions).
env:
  name: synthetic/reach-sparse
  benchmark: synthetic
data:
  # 50-step episodes have 51 frames, too short for 200-frame shortcut windows: the shortcut sequences are refined
  # from the target batch itself (batch_length 50 fits an episode).
  window_length: null
