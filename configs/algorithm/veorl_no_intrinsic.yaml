# Ablation: no intrinsic reward (omega = 0); the plan stream still gives the latent behaviours.
defaults:
  - veorl
  - _self_
behavior:
  omega: 0.0
