seed: 100
device: cpu
threads: 1
run_dir: /tmp/ban_exp/V_omega005
env:
  name: synthetic/reach-sparse
  benchmark: synthetic
  image_size: 32
  kwargs: {}
data:
  target_dir: data/protocol/mechanism_small/target/reach-sparse
  source_dir: data/protocol/mechanism_small/source/synthetic-b0f914dd
  cache_dir: null
  batch_size: 16
  batch_length: 32
  source_batch_size: null
  source_length: 32
  window_length: null
  source_fraction: 1.0
model:
  cnn_depth: 8
  encoder_kernel: 4
  deter_dim: 64
  hidden_dim: 64
  stoch_dim: 16
  stoch_type: gaussian
  num_classes: 32
  num_codes: 16
  ban_projection: mlp
  code_dim: 8
  ban_hidden: 64
  dead_code_steps: 20
  ban_input: difference
  code_restart: ema
  code_usage_decay: 0.99
  code_usage_threshold: 0.05
  code_restart_interval: 50
  codebook_kmeans_init: true
  behavior_head_mode: categorical
  units: 64
  reward_layers: 2
  reward_ensemble: 1
  discount_head: false
  actor_layers: 2
  critic_layers: 2
  separate_ban_encoder: false
  separate_plan_decoder: false
algorithm:
  name: veorl
  ban:
    alpha: 1.0
    beta: 1.0
    vq_distance: l2
    mmd_weight: 0.0
    mmd_kind: linear
    behavior_cloning: true
    prior_image_weight: 1.0
    free_nats: 1.0
    kl_balance: 0.8
  world_model:
    mmd_weight: 5.0
    mmd_kind: linear
    mmd_form: none
    use_source: true
    cached_labels: true
    trunk:
      free_nats: 1.0
      kl_balance: 0.8
    plan:
      free_nats: 1.0
      kl_balance: 0.8
  behavior:
    horizon: 14
    plan_stream: rerooted
    intrinsic_states: sample
    omega: 0.005
    gamma: 0.99
    lmbda: 0.95
    rho: null
    entropy_coef: 0.0001
    actor_dist: null
    use_latent: true
    slow_interval: 50
    reward_alignment: next
    reverse_lambda_bug: false
    value_stop_grad: false
    use_discount_head: false
    return_norm: none
    entropy_scale: none
    pessimism: 0.0
  ban_gate:
    enabled: false
    min_perplexity: 4.0
    min_action_nmi: 0.05
    clusters: 8
optim:
  model_lr: 0.0006
  model_eps: 1.0e-05
  actor_lr: 0.0001
  value_lr: 0.0001
  eps: 1.0e-05
  grad_clip: 100.0
schedule:
  kind: sequential
  ban_updates: 300
  world_model_updates: 600
  policy_updates: 300
  rounds: 4
  handover:
  - warm_start_encoder
  - warm_start_decoder
eval:
  episodes: 20
  interval: 100
  at_start: true
  record: 2
  max_steps: null
  imagined_video: true
logger:
  backend: csv
  interval: 25
  progress: false
  project: veorl
checkpoint:
  interval: 300
  resume: true
init:
  ban_from: null
  freeze_ban: true
stop_after: null
