# Ablation: no source videos; the BAN and the plan net learn from the target data alone (no MMD either, and the
# source buffer is never opened or sampled).
defaults:
  - veorl
  - _self_
ban:
  mmd_weight: 0.0
world_model:
  mmd_weight: 0.0
  use_source: false
