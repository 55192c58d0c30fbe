# @package _global_
# Crafter standing in for MineDojo (17 discrete actions, one-hot; success ends the episode); omega 1e-5,
# REINFORCE (rho = 1) and eta 3e-4 as the paper's MineDojo settings; categorical latents and a discount head.
# CPU-sized: the sizes are the model group's (default model=paper: the Meta-World column's GRU 200, 200 units,
# here with 32 x 32 categorical latents), not MineDojo's; preset=minedojo_paper gives the paper's MineDojo column
# (GRU 4096, units 1024, depth 96, 5-layer actor and critic, its learning rates) for a GPU.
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
