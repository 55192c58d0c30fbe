# Offline DreamerV2, the paper's primary baseline: the same trunk net (encoder, RSSM, decoder, reward head), actor
# and critic as VeoRL, with no BAN, no plan net, no source videos, no latent-behaviour input and no intrinsic
# reward. Its schedule has no BAN stage (schedule.ban_updates is ignored).
defaults:
  - veorl
  - _self_
name: dreamerv2
ban:
  mmd_weight: 0.0
world_model:
  mmd_weight: 0.0
  use_source: false
behavior:
  plan_stream: none
  omega: 0.0
  use_latent: false
