# Meta-World v3 soccer from 64x64 pixels (500 steps, success at any step); omega 0.05 (paper). The offline-to-online
# finetuning target of Meta-World: unseen in the offline data (six tasks), two stages (fetch the ball, push it
# into the goal).
name: metaworld/soccer
benchmark: metaworld
