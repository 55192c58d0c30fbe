# The paper's MineDojo sizes (Table "hyperparameters", MineDojo column): encoder depth 96 (Conv3-96; see README
# "Paper form and reference-code form" for the kernel), GRU 4096, RSSM units 1024, 32 x 32 categorical latents,
# 5-layer actor and critic MLPs, K = 50 codes. Where the paper is silent, the reference code's MineDojo values:
# MLPs of 400 units, a 5-layer reward head, a discount head. A GPU size: about 230M parameters at 64x64 (trunk and
# plan RSSMs about 80M each).
# The learning rates, eta, omega and rho of that column are not model sizes: preset=minedojo_paper sets them.
cnn_depth: 96
decoder_kernels: null  # the image decoder's stride-2 kernels, e.g. [4, 4, 4, 6] for 48 px (null: for env.image_size)
deter_dim: 4096
hidden_dim: 1024
stoch_dim: 32
stoch_type: categorical
num_classes: 32
num_codes: 50
ban_projection: identity
code_dim: 8  # ban_projection=mlp only; identity codes are [e_{t-1}, e_t], 2 x the embedding size
ban_hidden: 128  # ban_projection=mlp only
dead_code_steps: 0
behavior_head_mode: categorical
units: 400
reward_layers: 5
discount_head: true
actor_layers: 5
critic_layers: 5
separate_ban_encoder: false
separate_plan_decoder: false
