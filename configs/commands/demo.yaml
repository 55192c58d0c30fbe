# The one-command demo (veorl demo): a small Meta-World target dataset and source clip set, then all three
# stages with preset=cpu_small, evaluation and the report. Every step resumes if run again.
#   veorl demo                       # about 12 minutes on a 2-core CPU
#   veorl demo task=drawer-open train.eval.episodes=50
task: button-press
seed: 0
workers: 2
root: runs/demo
collect:
  env: metaworld/${task}
  recipe: medium
  episodes: 30
  out_dir: ${root}/data/target
  seed: ${seed}
  workers: ${workers}
  image_size: 64
  max_steps: null
  env_kwargs: {}
  policy_kwargs: {}
  progress: true
source:
  benchmark: metaworld
  clips: 60
  clip_length: 50
  min_length: 26
  out_dir: ${root}/data/source
  seed: ${seed}
  workers: ${workers}
  image_size: 64
  scenes: null
  progress: true
  import: {kind: null, root: null, options: {}}
# Training: configs/train.yaml with preset=cpu_small, env=metaworld_<task>, the folders above and
# run_dir=${root}/run. Pass train.<key>=<value> to override any training key, e.g. train.eval.episodes=50.
