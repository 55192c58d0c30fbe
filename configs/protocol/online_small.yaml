# Offline-to-online finetuning on a 2-core CPU (issue 19): VeoRL and DreamerV2 pretrained offline on Meta-World
# handle-press (32 px, preset=cpu_bench's model, batch and learning rates, the cpu_small datasets), then finetuned
# online on Meta-World soccer (unseen, two stages); a from-scratch online DreamerV2 as the floor; 3 seeds.
#   veorl benchmark online_small --workers 2      # -> benchmarks/results/online_small/ (online_curves.md / .png)
# Pretraining (handle-press, VeoRL and DreamerV2): 500 BAN / 1000 world-model / 250 policy updates (half of
# cpu_small's, to fit), only the final evaluation. Finetuning (soccer, every algorithm): no offline updates, 6
# rounds of 1 episode of 150 steps + 50 world-model + 25 policy updates (900 env steps in all), 10 evaluation
# episodes of 150 steps at 0, 300, 600 and 900 env steps; VeoRL and DreamerV2 start from their handle-press run
# of the same seed (init.from_run, the BAN frozen) with the online episodes joining handle-press's target data;
# dreamerv2_scratch starts untrained on the online episodes alone (online.buffer_start=empty).
# PROVISIONAL sizes: not yet tuned on the tuning seed (configs/protocol/online_small_tuning.yaml, seed 100, the
# same runs and data); choose them there, never on these seeds' evaluations.
# COST, an ESTIMATE (2-core CPU, --workers 2, 1 thread per run): 107-130 min of runs, plus ~15 min of dataset
# builds unless data/protocol/cpu_small_32px already holds cpu_small's (the same folders): within the issue's
# 2.5 h. Per-update times, minimum-median, from benchmarks/protocol_cost.py on the pretraining task (2026-12-18,
# a shared machine at load ~3 on 2 cores): VeoRL BAN 0.74-0.86 s, world model 1.08-1.35 s, policy 0.57-0.75 s;
# DreamerV2 world model 0.64-0.70 s, policy 0.67-1.25 s; an evaluation step ~25 ms. Start-up and data loading
# ~30 s per run, from a measured tiny run (a 2-update pretraining: 29-32 s in all; then one online soccer round
# of 10 + 5 updates with 2 evaluations: 86-88 s). Per run: pretraining VeoRL 28-34 min, DreamerV2 15-18 min;
# finetuning VeoRL 10-12 min, DreamerV2 (pretrained or scratch) 8-10 min. The 15 runs list-scheduled in the
# harness's order on 2 slots: 107-130 min. The online updates are taken to cost what the offline updates of the
# same stage do (same batch and model). Cross-check: cpu_small (twice these pretraining updates, 500-step
# evaluations) took 114 min for its 6 runs and 6 reference runs. (protocol_cost.py ran on a copy of this file with
# the handle-press task alone: it measures every algorithm on one task, and dreamerv2_scratch has no run there.)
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
            online.episodes_per_round=1, online.max_steps=150, online.model_updates=50, online.policy_updates=25,
            online.eval_interval_steps=300, eval.interval=0]
scratch: [dreamerv2_scratch]
seeds: [0, 1, 2]
common: [preset=cpu_bench, env.image_size=32, eval.max_steps=150]
data_root: data/protocol/cpu_small_32px
eval_seeds_note: >-
  Each run evaluates on eval.episodes episodes (10 with preset=cpu_bench) of 150 steps of an env seeded with the
  training seed + 10000: the same episodes for every algorithm with the same seed, different between seeds. Online
  episode k of a run is collected in the env seeded with the training seed + 20000 + k. The handle-press datasets
  (collect seed 0, source seed 0; the cpu_small protocol's) are shared by all runs; the soccer runs read them too.
