# @package _global_
# Crafter "cobblestone" (MineDojo's harvest cobblestone with a wooden pickaxe): the online finetuning target of the
# Crafter offline-to-online pair (pretrained on crafter_harvest_sand). It needs a tool: collect_stone 3 times
# (src/veorl_torchrl/envs/crafter.py, CRAFTER_TASKS), reached only through the chain wood -> table -> wooden
# pickaxe -> stone, a harder, multi-stage task than harvest_sand. The Crafter settings (categorical latents, discount
# head, eta 3e-4) are those of env/crafter.yaml.
defaults:
  - crafter
  - _self_

env:
  name: crafter/cobblestone
