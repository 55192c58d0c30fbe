# mechanism_small with the alignment and intrinsic-reward options that the tuning seed (100) showed working on
# the instruments (benchmarks/results/mechanism_small_tuning_round3/tuning_notes.md), not on success:
# - stage-1 MMD on the BAN's projected transition inputs z_e, on scale-normalised values, weight 1
#   (algorithm.ban.mmd_on=behavior_input, mmd_kind=linear_normalized): source clips' codes follow their hidden
#   movement (NMI 0.112 vs 0.016 without MMD) and the plan net's source shortcut sequences keep 24.7 positions
#   (vs 2.1);
# - the intrinsic reward on the priors' means, rescaled to the task reward's spread, omega 1
#   (algorithm.behavior.intrinsic_states=mean, intrinsic_norm=task, omega=1.0), for VeoRL with and without source.
# The same tasks, datasets, seeds and evaluation episodes as configs/protocol/mechanism_small.yaml, whose offline
# DreamerV2 rows (unchanged by these options) are the comparison.
# The committed results ran before preset=mechanism_small turned the BAN gate on; gate_verdicts.txt in the results
# folder says which runs it would have stopped (a rerun now stops those after stage 1 and lists them).
#   veorl benchmark mechanism_small_aligned --workers 2    # -> benchmarks/results/mechanism_small_aligned/
name: mechanism_small_aligned
algorithms:
  veorl: [algorithm=veorl, algorithm.ban.mmd_weight=1.0, algorithm.ban.mmd_kind=linear_normalized,
          algorithm.ban.mmd_on=behavior_input, algorithm.behavior.intrinsic_states=mean,
          algorithm.behavior.intrinsic_norm=task, algorithm.behavior.omega=1.0]
  veorl_no_source: [algorithm=veorl_no_source, algorithm.behavior.intrinsic_states=mean,
                    algorithm.behavior.intrinsic_norm=task, algorithm.behavior.omega=1.0]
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
  training seed + 10000 (the same episodes for every algorithm with the same seed, here and in mechanism_small).
  The datasets (collect seed 0, source seed 0) are those of mechanism_small.
