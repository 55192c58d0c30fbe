name: online_small
algorithms:
  veorl:
  - algorithm=veorl
  dreamerv2:
  - algorithm=dreamerv2
  dreamerv2_scratch:
  - algorithm=dreamerv2
  - online.buffer_start=empty
  - schedule.ban_updates=0
  - schedule.world_model_updates=0
  - schedule.policy_updates=0
tasks:
  handle-press:
    env: metaworld_handle_press
    target:
    - env=metaworld/handle-press
    - recipe=medium
    - episodes=200
    - workers=2
    - image_size=32
    source:
    - benchmark=metaworld
    - clips=300
    - workers=2
    - image_size=32
    algorithms:
    - veorl
    - dreamerv2
    train:
    - schedule.ban_updates=500
    - schedule.world_model_updates=1000
    - schedule.policy_updates=250
    - eval.interval=0
    - eval.at_start=false
  soccer:
    env: metaworld_soccer
    train:
    - schedule.world_model_updates=0
    - schedule.policy_updates=0
    - online.enabled=true
    - online.rounds=6
    - online.episodes_per_round=1
    - online.max_steps=150
    - online.model_updates=100
    - online.policy_updates=100
    - online.buffer_start=empty
    - online.eval_interval_steps=300
    - eval.interval=0
    pretrained_on: handle-press
seeds:
- 0
- 1
- 2
common:
- preset=cpu_bench
- env.image_size=32
- eval.max_steps=150
data_root: data/protocol/cpu_small_32px
eval_seeds_note: 'Each run evaluates on eval.episodes episodes (10 with preset=cpu_bench) of 150 steps of an env seeded with the training seed + 10000: the same episodes for every algorithm with the same seed, different between seeds. Online episode k of a run is collected in the env seeded with the training seed + 20000 + k. The handle-press datasets (collect seed 0, source seed 0; the cpu_small protocol''s) are shared by all runs; the soccer runs read them too.'
references:
- zero
- random
scratch:
- dreamerv2_scratch
