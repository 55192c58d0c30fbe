# VeoRL as the paper describes it (the reference code's forms are switches; see preset/reference.yaml).
name: veorl
ban:
  alpha: 1.0
  beta: 1.0
  vq_distance: l2
  mmd_weight: 5.0
  mmd_kind: linear
  behavior_cloning: true
world_model:
  mmd_weight: 5.0
  mmd_kind: linear
  use_source: true
  trunk: {}
  plan: {}
behavior:
  horizon: 15
  plan_stream: rerooted
  # null: the paper's value for env.benchmark (metaworld 0.05, highway 0.1, crafter 1e-5); 0 turns it off
  omega: null
  gamma: 0.99
  lmbda: 0.95
  # null: 0 (dynamics backpropagation) for continuous actions, 1 (REINFORCE) for discrete
  rho: null
  entropy_coef: 1.0e-4
  # null: truncated_normal (continuous) or onehot (discrete); normal is the reference code's
  actor_dist: null
  use_latent: true
  slow_interval: 100
  reward_alignment: next
  reverse_lambda_bug: false
  value_stop_grad: false
  use_discount_head: false
