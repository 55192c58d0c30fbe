# The paper's sizes (Meta-World/CARLA): GRU 200, hidden 200, 50 Gaussian latents, K = 50 codes, MLPs of 400.
cnn_depth: 32
decoder_kernels: null  # the image decoder's stride-2 kernels, e.g. [4, 4, 4, 6] for 48 px (null: for env.image_size)
deter_dim: 200
hidden_dim: 200
stoch_dim: 50
stoch_type: gaussian
num_classes: 32
num_codes: 50
ban_projection: identity
code_dim: 8  # ban_projection=mlp only; identity codes are [e_{t-1}, e_t], 2 x the embedding size
ban_hidden: 128  # ban_projection=mlp only
dead_code_steps: 0
behavior_head_mode: categorical
units: 400
reward_layers: 2
discount_head: false
actor_layers: 4
critic_layers: 3
separate_ban_encoder: false
separate_plan_decoder: false
