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
# clips with fewer frames are skipped and counted (simulated: episode ended early; imported: a short video,
# folder or episode, after frame_stride)
min_length: 26
# imported videos only: cut longer sources into consecutive clips of this many frames (a tail shorter than
# min_length is dropped and counted); null keeps every source whole. Simulated clips: use clip_length.
max_length: null
out_dir: data/source/${benchmark}
seed: 0
workers: 1
image_size: 64
# null: the benchmark's default scene set; a scene-set name (e.g. control); or a list of scene names
scenes: null
progress: true

# Set import.kind to read a user's videos instead: video_folder | image_folders | bridge | nuscenes | npz | lerobot
#   veorl make-source import.kind=image_folders import.root=/path/to/frames out_dir=data/source/mine min_length=20
# An unknown kind or option, or a value of the wrong type, stops at once with one line naming it and what is allowed.
# Paths found but not read (symlink loops, broken links) are listed in the report under "ignored".
import:
  kind: null
  root: null
  # The loader's options. image_size, min_length and max_length follow the top-level keys (override them here
  # if the import needs other values); add a loader's own option with +import.options.<name>=<value>, e.g.
  # +import.options.fps=10 (image_folders, npz), +import.options.camera=images1 (bridge),
  # +import.options.video_key=observation.images.top (lerobot), +import.options.frame_stride=2 (every loader).
  options:
    image_size: ${image_size}
    min_length: ${min_length}
    max_length: ${max_length}
    # when the frames of one source change size part-way (resizing both would fake motion):
    # skip (the source is skipped and named in the report, with the sizes and the first frame that differs) |
    # resize (resize every frame anyway, listed in the report) | split (cut the source at each change, listed)
    on_size_change: skip

hydra:
  run:
    dir: outputs/make_source/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
