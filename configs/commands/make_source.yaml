# Build an action-free, out-of-domain source clip set for a benchmark (no target task in it).
#   python examples/make_source_set.py benchmark=metaworld clips=500
# Or import your own videos instead of simulating (see `import` below).

# metaworld (Franka Kitchen play + other Meta-World tasks, other cameras, tinted) | highway (other road
# scenarios, zoom, night colours) | crafter (other worlds, another behaviour, other view) | synthetic (the
# synthetic world's source look with a goal-seeking expert; scenes=control: the same look, random actions)
# Every simulated clip also gets a hidden side file, hidden/ep_{i:06d}.hidden.npz (its actions and positions, for
# diagnosis only; training never reads it).
benchmark: metaworld
clips: 500
clip_length: 100
# clips whose episode ends earlier than this many frames are skipped and counted
min_length: 26
out_dir: data/source/${benchmark}
seed: 0
workers: 1
image_size: 64
# null: the benchmark's default scene set; a scene-set name (e.g. control); or a list of scene names
scenes: null
progress: true

# Set import.kind to read a user's videos instead: video_folder | image_folders | bridge | nuscenes | npz | lerobot
import:
  kind: null
  root: null
  options: {}

hydra:
  run:
    dir: outputs/make_source/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
