# Collect an offline target dataset with a scripted behaviour policy.
#   python examples/collect_dataset.py env=metaworld/drawer-open recipe=medium episodes=200 workers=2
# A run resumes: completed episodes in out_dir are kept, the rest are collected.

# metaworld/<task> (button-press, drawer-open, handle-pull, handle-press, plate-slide, coffee-push or any
# other Meta-World v3 task), highway, or crafter/<task> (harvest_log, harvest_water, harvest_sand, cobblestone,
# place_table: the MineDojo tasks mapped to Crafter achievements, see veorl_torchrl/envs/crafter.py)
env: metaworld/button-press
# expert | medium (calibrated to about 40% success) | random
recipe: medium
episodes: 200
out_dir: data/${env}/${recipe}
seed: 0
workers: 1
image_size: 64
# null: the env's own limit (Meta-World 500, highway 1000, Crafter 1000)
max_steps: null
# extra arguments of the env factory, e.g. {camera: corner, fast_render: true} or {action_repeat: 1}
env_kwargs: {}
# extra arguments of the policy factory
policy_kwargs: {}
progress: true

hydra:
  run:
    dir: outputs/collect/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
