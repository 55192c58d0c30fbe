# Ablation: no MMD alignment of source and target embeddings (the plan net still trains on the source clips).
defaults:
  - veorl
  - _self_
ban:
  mmd_weight: 0.0
world_model:
  mmd_weight: 0.0
