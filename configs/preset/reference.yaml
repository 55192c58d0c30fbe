# @package _global_
# Every reference-code form on (README "Paper form and reference-code form"), including its bugs, for
# reproducing the authors' code: MLP-projected 8-d codes, squared VQ distance, regression F_BC, no BC in the BAN
# stage, detached F_BC input, reference shortcut sequences, unmasked plan KL, separate BAN encoder and plan
# decoder (warm-started at the hand-over), omega = 1, untruncated Normal actions, time-reversed lambda-returns,
# r_hat(s_t) rewards, detached value bootstrap, batch 50 x 50, 10 evaluation episodes, and a stage-2 MMD
# (mmd_form=shortcut, the closest offered form: the code's MMD over zero-padded frames is not offered). Already the
# defaults: its kernel-4 encoder and its 15 imagined states (horizon=14).
defaults:
  - override /model: paper
model:
  ban_projection: mlp
  code_dim: 8
  behavior_head_mode: regression
  separate_ban_encoder: true
  separate_plan_decoder: true
data:
  batch_size: 50
  batch_length: 50
algorithm:
  ban:
    vq_distance: squared
    behavior_cloning: false
  world_model:
    mmd_form: shortcut
    plan: {form: reference, mask_kl: false, bc_detach_input: true}
  behavior:
    omega: 1.0
    actor_dist: normal
    reverse_lambda_bug: true
    reward_alignment: current
    value_stop_grad: true
schedule:
  kind: sequential
  ban_updates: 40000
  world_model_updates: 40000
  policy_updates: 50000
eval:
  episodes: 10
  interval: 3000
