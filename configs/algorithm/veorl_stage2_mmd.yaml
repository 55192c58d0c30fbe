# MMD in the world-model stage too (ours; the default until issue 16): the encoder's embeddings of the kept
# (unpadded) source shortcut frames against those of the target trunk frames, weight
# algorithm.world_model.mmd_weight. algorithm=veorl has the paper's form, MMD in the BAN stage only (Algorithm 1);
# the reference code has a stage-2 MMD over zero-padded frames (not offered: the padding biases the means).
defaults:
  - veorl
  - _self_
world_model:
  mmd_form: shortcut
