# The paper's MMD: only in the BAN stage (Algorithm 1, "Train the image encoder using l_MMD"), none in the
# world-model stage. algorithm=veorl keeps a stage-2 MMD on the kept source shortcut frames (README "Paper form and
# reference-code form").
defaults:
  - veorl
  - _self_
world_model:
  mmd_form: none
