# @package _global_
# The paper's MineDojo column (Table "hyperparameters") for a GPU, with env=crafter standing in for MineDojo:
#   veorl train env=crafter preset=minedojo_paper
# model=minedojo_paper (GRU 4096, RSSM units 1024, encoder depth 96, 32 x 32 categorical latents, 5-layer actor
# and critic), world-model lr 1e-4, actor and critic lr 3e-5, eta 3e-4, omega 1e-5, rho 1 (REINFORCE), 30k BAN
# updates. Where the paper is silent, the reference code's MineDojo values: Adam eps 1e-8, batch 16 x 32,
# 40k world-model and 50k policy updates, an evaluation every 10 000 policy updates (of the paper's 50 episodes).
# Not set here: the reference code's MineDojo KL scale 0.1 and gamma 0.997 (the paper's gamma is 0.99).
defaults:
  - override /model: minedojo_paper
device: cuda
threads: null
data:
  batch_size: 16
  batch_length: 32
  source_length: 25
optim:
  model_lr: 1.0e-4
  model_eps: 1.0e-8
  actor_lr: 3.0e-5
  value_lr: 3.0e-5
  eps: 1.0e-8
algorithm:
  behavior:
    omega: 1.0e-5
    rho: 1.0
    entropy_coef: 3.0e-4
schedule:
  ban_updates: 30000
  world_model_updates: 40000
  policy_updates: 50000
eval:
  episodes: 50
  interval: 10000
