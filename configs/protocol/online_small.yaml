# Offline-to-online finetuning on a 2-core CPU (issue 19): VeoRL and DreamerV2 pretrained offline on Meta-World
# handle-press (32 px, preset=cpu_bench's model, batch and learning rates, the cpu_small datasets), then finetuned
# online on Meta-World soccer (unseen, two stages); a from-scratch online DreamerV2 as the floor; 3 seeds.
#   veorl benchmark online_small --workers 2      # -> benchmarks/results/online_small/ (online_curves.md / .png)
# Pretraining (handle-press, VeoRL and DreamerV2): 500 BAN / 1000 world-model / 250 policy updates (half of
# cpu_small's, to fit), only the final evaluation. Finetuning (soccer, every algorithm): no offline updates, 6
# rounds of 1 episode of 150 steps + 100 world-model + 100 policy updates (900 env steps in all), on the soccer
# episodes alone (online.buffer_start=empty), 10 evaluation episodes of 150 steps at 0, 300, 600 and 900 env
# steps; VeoRL and DreamerV2 start from their handle-press run of the same seed (init.from_run, the BAN frozen);
# dreamerv2_scratch starts untrained.
# SIZES CHOSEN ON THE TUNING SEED (100) ONLY: three finetuning settings were run there
# (configs/protocol/online_small_tuning*.yaml; benchmarks/results/online_small_tuning*/tuning_notes.md): round 1
# (soccer joins handle-press's rows, ~1% of samples, 50 + 25 updates), round 2 (soccer alone, 100 + 100) and
# round 3 (half of each batch from soccer, 100 + 100). The rule: the highest mean final return of the two
# pretrained agents; round 1 5.6, round 2 15.9, round 3 5.9 -> round 2's settings. Round 2 is also the only one
# whose world models predict soccer's returns at soccer's scale (5.5 / 69 against 1.8 / 30; rounds 1 and 3 predict
# 100-260). No setting made any agent improve on seed 100 within 900 env steps; the budget is what fits the CPU.
# COST (2-core CPU, --workers 2, 1 thread per run), from the seed-100 runs' wall times: pretraining VeoRL 28 min,
# DreamerV2 16 min; finetuning VeoRL 11-19 min, DreamerV2 8-13 min, scratch 11 min. 15 runs on 2 slots: about
# 110 min (plus ~15 min of dataset builds unless data/protocol/cpu_small_32px already holds cpu_small's), within
# the issue's 2.5 h; MEASURED 101 min (2026-12-18, the datasets already built), plus 2 min for the 12 reference
# runs. The paper finetunes for 100k+ env steps; this is 900.
name: online_small
algorithms:
  veorl: [algorithm=veorl]
  dreamerv2: [algorithm=dreamerv2]
  dreamerv2_scratch: [algorithm=dreamerv2, online.buffer_start=empty, schedule.ban_updates=0,
                      schedule.world_model_updates=0, schedule.policy_updates=0]
tasks:
  handle-press:
    env: metaworld_handle_press
    target: [env=metaworld/handle-press, recipe=medium, episodes=200, workers=2, image_size=32]
    source: [benchmark=metaworld, clips=300, workers=2, image_size=32]
    algorithms: [veorl, dreamerv2]
    train: [schedule.ban_updates=500, schedule.world_model_updates=1000, schedule.policy_updates=250,
            eval.interval=0, eval.at_start=false]
  soccer:
    env: metaworld_soccer
    pretrained_on: handle-press
    train: [schedule.world_model_updates=0, schedule.policy_updates=0, online.enabled=true, online.rounds=6,
            online.episodes_per_round=1, online.max_steps=150, online.model_updates=100, online.policy_updates=100,
            online.buffer_start=empty, online.eval_interval_steps=300, eval.interval=0]
scratch: [dreamerv2_scratch]
# reference lines: the zero-action and uniform-random policies on every task x seed, on the agents' evaluation
# episodes (added after the first 15 runs had finished; they change none of them)
references: [zero, random]
seeds: [0, 1, 2]
common: [preset=cpu_bench, env.image_size=32, eval.max_steps=150]
data_root: data/protocol/cpu_small_32px
eval_seeds_note: >-
  Each run evaluates on eval.episodes episodes (10 with preset=cpu_bench) of 150 steps of an env seeded with the
  training seed + 10000: the same episodes for every algorithm with the same seed, different between seeds. Online
  episode k of a run is collected in the env seeded with the training seed + 20000 + k. The handle-press datasets
  (collect seed 0, source seed 0; the cpu_small protocol's) are shared by all runs; the soccer runs read them too.
