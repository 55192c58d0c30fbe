# Ablation: actor and critic without the latent-behaviour input (the intrinsic reward stays).
defaults:
  - veorl
  - _self_
behavior:
  use_latent: false
