# The paper's offline-to-online experiment at paper scale (GPU): VeoRL and DreamerV2 pretrained offline on the six
# Meta-World tasks of configs/protocol/paper.yaml (preset=paper: 40k BAN / 40k world-model / 50k policy updates,
# the same datasets: 200 medium episodes per task, 500 shared source clips), then finetuned online on soccer; a
# from-scratch online DreamerV2 as the floor (task soccer-scratch: it reads button-press's datasets only for the
# action space and starts from an empty buffer); 3 seeds.
#   veorl benchmark online_paper --workers 1       # -> benchmarks/results/online_paper/ (online_curves.md / .png)
# The paper pretrains one agent on the six tasks' data; a run here trains on one task's dataset, so each of the
# six pretrained agents is finetuned on soccer (tasks soccer-from-<task>, init.from_run of the same algorithm and
# seed), and online_curves.png draws the from-scratch floor in each of their panels.
# Online phase (our sizes; the paper gives none we follow): no offline updates, 100 rounds of one 500-step episode
# + 100 world-model + 100 behaviour updates (one update per 5 env steps, DreamerV2's train_every; 50k env steps in
# all), the online episodes joining the pretraining task's target data, 20 evaluation episodes every 5000 env
# steps (11 points).
# Expected time: NOT measured on a GPU (none was available). An estimate on one GPU, one run at a time: each
# pretraining run as in paper.yaml, about 1.5-2 h (130k updates at ~10-20 ms, latency-bound, plus its evaluations
# rendered on the CPU); each finetuning run about 0.5-0.6 h (20k updates at 10-20 ms: 3-7 min; 50k collected
# steps and 11 x 20 x 500 = 110k evaluation steps at ~10 ms per CPU-rendered step: 8 + 18 min). 36 pretraining
# + 36 finetuning + 3 from-scratch runs: about 75-95 GPU-hours (the pretraining 54-72 h of it).
name: online_paper
algorithms:
  veorl: [algorithm=veorl]
  dreamerv2: [algorithm=dreamerv2]
  dreamerv2_scratch: [algorithm=dreamerv2, online.buffer_start=empty, schedule.ban_updates=0,
                      schedule.world_model_updates=0, schedule.policy_updates=0]
tasks:
  button-press:
    env: metaworld_button_press
    target: [env=metaworld/button-press, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
    algorithms: [veorl, dreamerv2]
  drawer-open:
    env: metaworld_drawer_open
    target: [env=metaworld/drawer-open, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
    algorithms: [veorl, dreamerv2]
  handle-pull:
    env: metaworld_handle_pull
    target: [env=metaworld/handle-pull, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
    algorithms: [veorl, dreamerv2]
  handle-press:
    env: metaworld_handle_press
    target: [env=metaworld/handle-press, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
    algorithms: [veorl, dreamerv2]
  plate-slide:
    env: metaworld_plate_slide
    target: [env=metaworld/plate-slide, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
    algorithms: [veorl, dreamerv2]
  coffee-push:
    env: metaworld_coffee_push
    target: [env=metaworld/coffee-push, recipe=medium, episodes=200, workers=4]
    source: [benchmark=metaworld, clips=500, workers=4]
    algorithms: [veorl, dreamerv2]
  soccer-from-button-press:
    env: metaworld_soccer
    pretrained_on: button-press
    algorithms: [veorl, dreamerv2]
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=100,
            online.episodes_per_round=1, online.max_steps=500, online.model_updates=100, online.policy_updates=100,
            online.eval_interval_steps=5000, eval.interval=0, eval.episodes=20]
  soccer-from-drawer-open:
    env: metaworld_soccer
    pretrained_on: drawer-open
    algorithms: [veorl, dreamerv2]
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=100,
            online.episodes_per_round=1, online.max_steps=500, online.model_updates=100, online.policy_updates=100,
            online.eval_interval_steps=5000, eval.interval=0, eval.episodes=20]
  soccer-from-handle-pull:
    env: metaworld_soccer
    pretrained_on: handle-pull
    algorithms: [veorl, dreamerv2]
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=100,
            online.episodes_per_round=1, online.max_steps=500, online.model_updates=100, online.policy_updates=100,
            online.eval_interval_steps=5000, eval.interval=0, eval.episodes=20]
  soccer-from-handle-press:
    env: metaworld_soccer
    pretrained_on: handle-press
    algorithms: [veorl, dreamerv2]
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=100,
            online.episodes_per_round=1, online.max_steps=500, online.model_updates=100, online.policy_updates=100,
            online.eval_interval_steps=5000, eval.interval=0, eval.episodes=20]
  soccer-from-plate-slide:
    env: metaworld_soccer
    pretrained_on: plate-slide
    algorithms: [veorl, dreamerv2]
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=100,
            online.episodes_per_round=1, online.max_steps=500, online.model_updates=100, online.policy_updates=100,
            online.eval_interval_steps=5000, eval.interval=0, eval.episodes=20]
  soccer-from-coffee-push:
    env: metaworld_soccer
    pretrained_on: coffee-push
    algorithms: [veorl, dreamerv2]
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=100,
            online.episodes_per_round=1, online.max_steps=500, online.model_updates=100, online.policy_updates=100,
            online.eval_interval_steps=5000, eval.interval=0, eval.episodes=20]
  soccer-scratch:
    env: metaworld_soccer
    pretrained_on: button-press
    algorithms: [dreamerv2_scratch]
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=100,
            online.episodes_per_round=1, online.max_steps=500, online.model_updates=100, online.policy_updates=100,
            online.eval_interval_steps=5000, eval.interval=0, eval.episodes=20]
scratch: [dreamerv2_scratch]
seeds: [0, 1, 2]
common: [preset=paper]
data_root: data/protocol/paper
eval_seeds_note: >-
  Each run evaluates on eval.episodes episodes (50 with preset=paper for the pretraining runs, 20 for the online
  ones) of an env seeded with the training seed + 10000: the same episodes for every algorithm with the same seed.
  Online episode k of a run is collected in the env seeded with the training seed + 20000 + k. Each task's dataset
  (collect seed 0) and the source clip set (source seed 0) are paper.yaml's, shared by all runs; the soccer runs
  read their pretraining task's.
