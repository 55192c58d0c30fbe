# Tiny sizes for tests and smoke runs (32 px frames).
cnn_depth: 4
decoder_kernels: null  # the image decoder's stride-2 kernels, e.g. [4, 4, 4, 6] for 48 px (null: for env.image_size)
deter_dim: 16
hidden_dim: 16
stoch_dim: 4
stoch_type: gaussian
num_classes: 4
num_codes: 5
ban_projection: identity
code_dim: 8  # ban_projection=mlp only; identity codes are [e_{t-1}, e_t], 2 x the embedding size
ban_hidden: 16  # ban_projection=mlp only
dead_code_steps: 0
behavior_head_mode: categorical
units: 16
reward_layers: 1
discount_head: false
actor_layers: 1
critic_layers: 1
separate_ban_encoder: false
separate_plan_decoder: false
