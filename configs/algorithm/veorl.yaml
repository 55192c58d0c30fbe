# VeoRL as the paper describes it, apart from the corrections that README "Paper form and reference-code form" names
# (the imagined rewards), each one key from the paper's form; the reference code's forms are switches too
# (preset/reference.yaml).
name: veorl
ban:
  alpha: 1.0
  beta: 1.0
  vq_distance: l2
  mmd_weight: 5.0
  # linear (the paper: squared distance of the mean embeddings) | kernel | linear_normalized | kernel_normalized
  # (ours: either on embeddings divided by their pooled spread, which shrinking them cannot satisfy)
  mmd_kind: linear
  # what MMD aligns: embedding (the paper: image embeddings) | behavior_input (ours: the BAN's projected
  # transition inputs z_e, what the quantizer assigns codes by)
  mmd_on: embedding
  behavior_cloning: true
  # the one-step plan-net KL: free nats (floor of its batch mean; 0: none) and balance (DreamerV2's and the
  # reference code's values)
  free_nats: 1.0
  kl_balance: 0.8
world_model:
  # the weight of a stage-2 MMD; used only with mmd_form=shortcut
  mmd_weight: 5.0
  mmd_kind: linear
  # none: MMD in the BAN stage only (the paper's Algorithm 1) | shortcut: MMD in this stage too, kept (unpadded)
  # source shortcut frames vs target trunk frames (algorithm=veorl_stage2_mmd; the reference code's stage-2 MMD
  # includes padded frames). none since the diagnosis of issue 16: with the stage-2 MMD the shared encoder
  # shrinks its embeddings and the trunk KL stays at the free nats.
  mmd_form: none
  use_source: true
  # true: label the target and source data once with the BAN when this stage starts (checkpointed), instead of
  # labelling each sampled window on every update (a labelling pass per update; with the shared encoder, labels
  # that drift as the encoder trains here)
  cached_labels: false
  # TrunkLoss / PlanNetLoss keyword arguments (objectives/trunk.py, plan_net.py); free nats and KL balance as above
  trunk: {free_nats: 1.0, kl_balance: 0.8}
  plan: {free_nats: 1.0, kl_balance: 0.8}
behavior:
  # H steps: H + 1 states s_0 .. s_H and H lambda-targets; the paper's L = H + 1 (L = 15, as the reference code)
  horizon: 14
  plan_stream: rerooted
  # what the intrinsic reward compares: sample (the paper's, the reference code's: the two streams' sampled states)
  # or mean (the two priors' means cat(E[z], h): depends on the action, not on the draws)
  intrinsic_states: sample
  # none (the paper's omega * r_bar) | task (ours: r_bar moved to zero mean and the task reward's std over the
  # batch's imagined steps, the statistics detached)
  intrinsic_norm: none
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
  # the slow critic (TorchRL target parameters): hard (HardUpdate, a copy every slow_interval updates: the paper's,
  # the reference code's) | soft (SoftUpdate, target += target_tau * (online - target) every update; ours)
  target_update: hard
  slow_interval: 100
  target_tau: 0.02
  # next: r_hat(s_{t+1}), our correction (the reward head is trained on the DreamerV2 layout, where row t holds
  # the reward of arriving at o_t) | current: r_hat(s_t), the paper's Eq. 6 as written and the reference code
  reward_alignment: next
  reverse_lambda_bug: false
  value_stop_grad: false
  use_discount_head: false
  # the stage-3 fast path (modules/codebook_tables.py): true computes the first layers that read a latent behaviour
  # (plan net, actor, critics) once per codebook row instead of per imagined state, and the actor loss reuses the
  # rollout's actor outputs; false runs the plain computation (the reference). The same values up to float rounding.
  fused: true
# the check after the BAN stage: stop before stage 2 when the codebook is degenerate on the target data (its
# perplexity, or the codes' NMI with k-means clusters of the actions, below a bound); off for tests, on in the
# benchmark protocols. Running the same run folder again goes on past it.
ban_gate:
  enabled: false
  # chosen on mechanism_small's tuning seed (100): the degenerate stage-1 BANs there had perplexity <= 2.36 and
  # NMI <= 0.013, the ones whose codes followed the actions >= 3.43 and >= 0.019
  # (benchmarks/results/mechanism_small_tuning_round3/tuning_notes.md)
  min_perplexity: 3.0
  min_action_nmi: 0.015
  clusters: 8
