# @package _global_
# Crafter standing in for MineDojo (17 discrete actions, one-hot; success ends the episode); omega 1e-5,
# REINFORCE (rho = 1) and eta 3e-4 as the paper's MineDojo settings; categorical latents and a discount head.
env:
  name: crafter/harvest_log
  benchmark: crafter
data:
  window_length: null
model:
  stoch_type: categorical
  stoch_dim: 32
  num_classes: 32
  discount_head: true
algorithm:
  behavior:
    entropy_coef: 3.0e-4
    use_discount_head: true
