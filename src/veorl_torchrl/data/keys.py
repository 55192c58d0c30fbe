"""Key names of the TensorDicts that flow through veorl_torchrl.

Sequences use the DreamerV2 layout: row ``t`` holds frame ``o_t`` (``pixels``), the action ``a_{t-1}`` that
led to it (``action``, zero at an episode start), the reward received on arriving at ``o_t`` (``reward``) and
``is_init`` (true at episode and slice starts, where the recurrent state is reset). Batches for the world
model are nested: ``("target", ...)`` holds target-domain sequences, ``("source", ...)`` action-free source
clips (no ``action``, no ``reward``), ``("target_window", ...)`` the long target window the plan net's
shortcut sequences are refined from.
"""

from __future__ import annotations

__all__ = [
    "ACTION",
    "BAN_LABEL",
    "DISCOUNT",
    "IS_INIT",
    "PIXELS",
    "REWARD",
    "SOURCE",
    "TARGET",
    "TARGET_WINDOW",
]

PIXELS = "pixels"
ACTION = "action"
REWARD = "reward"
DISCOUNT = "discount"
IS_INIT = "is_init"
# the BAN code of the transition o_{t-1} -> o_t, when cached with the data (-1 at episode starts)
BAN_LABEL = "ban_label"

TARGET = "target"
SOURCE = "source"
TARGET_WINDOW = "target_window"
