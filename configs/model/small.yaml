# A CPU size: about a tenth of the paper's compute per update. Dead-code restarts keep the smaller codebook in use.
cnn_depth: 16
decoder_kernels: null  # the image decoder's stride-2 kernels, e.g. [4, 4, 4, 6] for 48 px (null: for env.image_size)
deter_dim: 128
hidden_dim: 128
stoch_dim: 32
stoch_type: gaussian
num_classes: 32
num_codes: 16
ban_projection: identity
code_dim: 8  # ban_projection=mlp only; identity codes are [e_{t-1}, e_t], 2 x the embedding size
ban_hidden: 128  # ban_projection=mlp only
dead_code_steps: 20
behavior_head_mode: categorical
units: 256
reward_layers: 2
discount_head: false
actor_layers: 3
critic_layers: 3
separate_ban_encoder: false
separate_plan_decoder: false
