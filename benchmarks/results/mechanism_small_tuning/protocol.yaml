name: mechanism_small_tuning
algorithms:
  veorl:
  - algorithm=veorl
  dreamerv2:
  - algorithm=dreamerv2
  veorl_no_source:
  - algorithm=veorl_no_source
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
- 100
common:
- preset=mechanism_small
data_root: data/protocol/mechanism_small
eval_seeds_note: Each run evaluates its policy on eval.episodes episodes (20 with preset=mechanism_small) of an env seeded with the training seed + 10000 (the same episodes for every algorithm with the same seed). The datasets (collect seed 0, source seed 0) are built once; the two tasks' target sets are the same episodes.
