# Meta-World v3 handle-press from 64x64 pixels (500 steps, success at any step); omega 0.05 (paper)
name: metaworld/handle-press
benchmark: metaworld
