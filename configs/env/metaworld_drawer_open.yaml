# Meta-World v3 drawer-open from 64x64 pixels (500 steps, success at any step); omega 0.05 (paper)
name: metaworld/drawer-open
benchmark: metaworld
