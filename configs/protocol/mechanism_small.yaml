# Where videos carry what the target data lacks: synthetic/reach-sparse (reward 1 only at a success step) from
# 32 px frames. The target data is uniform random behaviour (100 episodes of 50 steps: few successes); the source
# clips are the goal-seeking expert in a shifted look (a yellow disc on khaki instead of an orange square on navy),
# action-free and reward-free. Controls: VeoRL without source clips, and VeoRL with a control source set of random
# behaviour in the same shifted look (task reach-sparse-control: same target data, VeoRL only).
# The committed results ran before preset=mechanism_small turned the BAN gate on; gate_verdicts.txt in the results
# folder says which runs it would have stopped (a rerun now stops those after stage 1 and lists them).
#   veorl benchmark mechanism_small --workers 2        # -> benchmarks/results/mechanism_small/
# Settings chosen on the tuning seed only: configs/protocol/mechanism_small_tuning.yaml (seed 100).
name: mechanism_small
algorithms:
  veorl: [algorithm=veorl]
  dreamerv2: [algorithm=dreamerv2]
  veorl_no_source: [algorithm=veorl_no_source]
tasks:
  reach-sparse:
    env: synthetic_reach_sparse
    target: [env=synthetic/reach-sparse, recipe=random, episodes=100, image_size=32]
    source: [benchmark=synthetic, clips=200, image_size=32]
  reach-sparse-control:
    env: synthetic_reach_sparse
    target: [env=synthetic/reach-sparse, recipe=random, episodes=100, image_size=32]
    source: [benchmark=synthetic, clips=200, image_size=32, scenes=control]
    algorithms: [veorl]
seeds: [0, 1, 2, 3, 4]
common: [preset=mechanism_small]
data_root: data/protocol/mechanism_small
eval_seeds_note: >-
  Each run evaluates its policy on eval.episodes episodes (20 with preset=mechanism_small) of an env seeded with the
  training seed + 10000 (the same episodes for every algorithm with the same seed). The datasets (collect seed 0,
  source seed 0) are built once; the two tasks' target sets are the same episodes.
