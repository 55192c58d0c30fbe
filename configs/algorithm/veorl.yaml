# VeoRL as the paper describes it, apart from the corrections that README "Paper form and reference-code form" names
# (the stage-2 MMD and the imagined rewards), each one key from the paper's form; the reference code's forms are
# switches too (preset/reference.yaml).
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
  # shortcut: MMD in this stage too, kept (unpadded) source shortcut frames vs target trunk frames (ours; the
  # reference code's stage-2 MMD includes padded frames) | none: MMD in the BAN stage only (the paper's
  # Algorithm 1; algorithm=veorl_paper_mmd)
  mmd_form: shortcut
  use_source: true
  trunk: {}
  plan: {}
behavior:
  # H steps: H + 1 states s_0 .. s_H and H lambda-targets; the paper's L = H + 1 (L = 15, as the reference code)
  horizon: 14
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
  # next: r_hat(s_{t+1}), our correction (the reward head is trained on the DreamerV2 layout, where row t holds
  # the reward of arriving at o_t) | current: r_hat(s_t), the paper's Eq. 6 as written and the reference code
  reward_alignment: next
  reverse_lambda_bug: false
  value_stop_grad: false
  use_discount_head: false
