name: mechanism_small_aligned
algorithms:
  veorl:
  - algorithm=veorl
  - algorithm.ban.mmd_weight=1.0
  - algorithm.ban.mmd_kind=linear_normalized
  - algorithm.ban.mmd_on=behavior_input
  - algorithm.behavior.intrinsic_states=mean
  - algorithm.behavior.intrinsic_norm=task
  - algorithm.behavior.omega=1.0
  veorl_no_source:
  - algorithm=veorl_no_source
  - algorithm.behavior.intrinsic_states=mean
  - algorithm.behavior.intrinsic_norm=task
  - algorithm.behavior.omega=1.0
tasks:
  reach-sparse:
    env: synthetic_reach_sparse
    target:
    - env=synthetic/reach-sparse
    - recipe=random
    - episodes=100
    - image_size=32
    source:
    - benchmark=synthetic
    - clips=200
    - image_size=32
  reach-sparse-control:
    env: synthetic_reach_sparse
    target:
    - env=synthetic/reach-sparse
    - recipe=random
    - episodes=100
    - image_size=32
    source:
    - benchmark=synthetic
    - clips=200
    - image_size=32
    - scenes=control
    algorithms:
    - veorl
seeds:
- 0
- 1
- 2
- 3
- 4
common:
- preset=mechanism_small
data_root: data/protocol/mechanism_small
eval_seeds_note: Each run evaluates its policy on eval.episodes episodes (20 with preset=mechanism_small) of an env seeded with the training seed + 10000 (the same episodes for every algorithm with the same seed, here and in mechanism_small). The datasets (collect seed 0, source seed 0) are those of mechanism_small.
