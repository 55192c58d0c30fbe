# Train VeoRL (all three stages), evaluate, and write a report folder:
#   veorl train env=metaworld_drawer_open preset=cpu_small data.target_dir=data/metaworld/drawer-open/medium
# Groups: env (the benchmark task), algorithm (veorl | dreamerv2 | veorl_no_latent | veorl_no_intrinsic |
# veorl_no_source | veorl_no_mmd | veorl_stage2_mmd), model (sizes: paper | small | debug | minedojo_paper), logger,
# preset (debug | cpu_small | cpu_bench | paper | reference | minedojo_paper).
# Every key and its meaning: src/veorl_torchrl/config.py (TrainConfig). Bad values fail before training starts.
defaults:
  - train_schema
  - algorithm: veorl
  - model: paper
  - logger: csv
  - _self_
  - preset: null
  # last, so that what is intrinsic to an env (discrete actions, no long windows) holds under every preset
  - env: metaworld_button_press

seed: 0
device: cpu
threads: 2
run_dir: runs/${env.name}/seed${seed}
env:
  image_size: 64
  kwargs: {}
# stop (with a checkpoint) after this many updates in all; a later run with the same run_dir resumes
stop_after: null

data:
  target_dir: data/${env.name}/medium
  source_dir: data/source/${env.benchmark}
  cache_dir: null
  reward_warn_bound: 10000.0  # warn, naming the episodes, when a target |reward| exceeds it (null: no check)
  batch_size: 16
  batch_length: 50
  source_batch_size: null
  source_length: 25
  window_length: 200
  # the first fraction of the source clips (an ablation: 0.25, 0.5, 1)
  source_fraction: 1.0
  # device=cuda: copy each sampled batch through pinned host memory without blocking the host
  pin_memory: true

optim:
  model_lr: 3.0e-4
  model_eps: 1.0e-5
  actor_lr: 8.0e-5
  value_lr: 8.0e-5
  eps: 1.0e-5
  grad_clip: 100.0
  # the divergence guard: a loss step whose |loss term| or gradient norm (before clipping) crosses a bound, or
  # whose gradient norm is `growth` x the median of its last `window`, stops the run before that update is
  # stepped (null: that bound off; non-finite always stops). Learning rates and the guard may change on resume.
  guard:
    max_loss: 1.0e6
    max_grad_norm: 1.0e6
    growth: 1.0e3
    window: 200
  # fp32 | bf16 (autocast of each loss step's forward; fast on GPUs and on CPUs with AMX) | fp16 (autocast and a
  # GradScaler: a step whose scaled gradients overflow is skipped and the scale lowered)
  precision: fp32

schedule:
  # sequential: BAN, then world model, then policy (reference code; the paper gives no round sizes) |
  # alternating: the paper's Algorithm 1
  kind: sequential
  ban_updates: 40000
  world_model_updates: 40000
  policy_updates: 50000
  rounds: 4
  # named stage hand-overs run when the first world-model phase starts (no-ops for shared modules)
  handover: [warm_start_encoder, warm_start_decoder]

eval:
  episodes: 50
  interval: 3000
  at_start: false  # also evaluate the untrained actor before the first policy update (the curve's start)
  record: 3
  max_steps: null
  imagined_video: true

checkpoint:
  interval: 1000
  resume: true
  keep_previous: true  # the checkpoint before the latest stays as checkpoint.prev.pt (a fallback)
  allow_data_change: false  # resume although the target/source files changed since the checkpoint (noted)

# cross-task codebook transfer: load the BAN (and codebook) of another run, e.g. init.ban_from=runs/<task A>/seed0
init:
  ban_from: null
  freeze_ban: true
  # a pretrained run (folder or checkpoint.pt) whose every module is loaded, e.g. to finetune it online
  from_run: null

# the online phase (offline-to-online finetuning in env.*): `rounds` x (collect `episodes_per_round` episodes
# with the current actor, then `model_updates` world-model and `policy_updates` behaviour updates); the BAN and
# its codebook stay frozen; the episodes are kept in <run_dir>/online/episodes (the update-to-data ratio is
# model_updates / (episodes_per_round x episode length))
online:
  enabled: false
  rounds: 20
  episodes_per_round: 1
  model_updates: 100
  policy_updates: 100
  max_steps: null  # steps per online episode (null: the env's own limit)
  exploration: sample  # sample (the actor's sample) | noise (its mode plus `noise`)
  noise: 0.3  # Gaussian std (continuous actions) or the probability of a random action (discrete)
  buffer_start: offline  # offline: the online episodes join the target data | empty: only they are trained on
  online_fraction: 0.0  # with buffer_start=offline, the share of each target batch from the online episodes alone
  eval_interval_steps: 0  # evaluate every N online env steps (0: only at the end)
  # processes that roll a round's episodes in parallel (1: in the training process); the episodes are the same
  # for any count (each depends on the weights and its seed), so a resume may change it
  workers: 1

hydra:
  run:
    dir: ${run_dir}/hydra
  job:
    chdir: false
