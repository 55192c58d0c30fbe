# A tiny model for the synthetic-world mechanism benchmark (32 px frames, configs/protocol/mechanism_small.yaml):
# the sizes of the tuning benchmarks benchmarks/ban_variants.py and behavior_collapse.py. The BAN is variant (e)
# of benchmarks/results/ban_variants.txt (seed 100), the only variant that kept the codebook alive and tied to
# movement there: an MLP of [e_{t-1}, e_t - e_{t-1}], usage-EMA restarts and a k-means start (with
# algorithm.ban.prior_image_weight=1 in preset=mechanism_small).
cnn_depth: 8
encoder_kernel: 4
decoder_kernels: null  # the image decoder's stride-2 kernels, e.g. [4, 4, 4, 6] for 48 px (null: for env.image_size)
deter_dim: 64
hidden_dim: 64
stoch_dim: 16
stoch_type: gaussian
num_classes: 32
num_codes: 16
ban_projection: mlp
ban_input: difference
code_dim: 8
ban_hidden: 64
dead_code_steps: 20
code_restart: ema
codebook_kmeans_init: true
behavior_head_mode: categorical
units: 64
reward_layers: 2
discount_head: false
actor_layers: 2
critic_layers: 2
separate_ban_encoder: false
separate_plan_decoder: false
