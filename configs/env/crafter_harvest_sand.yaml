# @package _global_
# Crafter "harvest sand" (MineDojo's harvest sand): the offline pretraining task of the Crafter offline-to-online
# pair (finetune on crafter_cobblestone). Crafter has no sand item, so the task maps to collect_sapling 3 times
# (src/veorl_torchrl/envs/crafter.py, CRAFTER_TASKS): like sand, saplings are harvested by hand from a ground block
# (grass), with no tool and no crafting. The Crafter settings (categorical latents, discount head, eta 3e-4) are
# those of env/crafter.yaml.
defaults:
  - crafter
  - _self_

env:
  name: crafter/harvest_sand
