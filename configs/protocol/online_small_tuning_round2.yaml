# TUNING seed, round 2 (seed 100 only; online_small_tuning was round 1). Round 1 finetuned on soccer with the
# soccer episodes mixed into handle-press's ~100k offline rows (online.buffer_start=offline: about 1% of the
# samples) and 50 + 25 updates per round: no algorithm improved on soccer in 900 env steps (veorl return 4.0 ->
# 3.2, dreamerv2 100.5 -> 8.0, scratch 11.0 -> 1.3; success 0 but dreamerv2's 0.2 at step 0). Round 2 changes
# only the finetuning: the pretrained agents train on the soccer episodes alone (buffer_start=empty) with
# 100 + 100 updates per round; the pretraining runs are round 1's (copied into the results folder, so skipped).
# TUNING seed of the online_small protocol: the same algorithms, tasks, datasets and settings, seed 100
# (evaluation env seed 10100, online episode k's env seed 20100 + k). The online_small sizes (pretraining updates,
# rounds, updates per round, evaluation interval) are provisional until chosen here, and only here:
#   veorl benchmark online_small_tuning --workers 2   # -> benchmarks/results/online_small_tuning/
# One seed: 5 runs, about 40-50 min with 2 at a time (an estimate from the per-run ones in online_small.yaml).
name: online_small_tuning_round2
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
seeds: [100]
common: [preset=cpu_bench, env.image_size=32, eval.max_steps=150]
data_root: data/protocol/cpu_small_32px
eval_seeds_note: >-
  Each run evaluates on eval.episodes episodes (10 with preset=cpu_bench) of 150 steps of an env seeded with the
  training seed + 10000: the same episodes for every algorithm with the same seed, different between seeds. Online
  episode k of a run is collected in the env seeded with the training seed + 20000 + k. The handle-press datasets
  (collect seed 0, source seed 0; the cpu_small protocol's) are shared by all runs; the soccer runs read them too.
