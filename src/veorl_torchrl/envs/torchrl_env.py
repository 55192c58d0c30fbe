"""Turn this package's gymnasium pixel envs into TorchRL envs.

``GymWrapper`` maps the ``"pixels"`` entry of a ``Dict`` observation to the ``"pixels"`` key (``uint8``,
``(3, H, W)``) and a ``"state"`` entry to ``"observation"``. Per-step info values named in ``info_keys``
(``"success"``, ``"crashed"``) become float32 entries of shape ``(1,)``: TorchRL 0.15's
``default_info_dict_reader`` calls ``.dtype`` on them, so Python floats are converted here first.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from torchrl.data import Unbounded
from torchrl.envs import EnvBase, GymWrapper
from torchrl.envs.gym_like import default_info_dict_reader

__all__ = ["ArrayInfo", "to_torchrl_env"]


class ArrayInfo(gym.Wrapper):
    """Map the named info values through ``np.asarray(float32)`` (missing ones become 0, e.g. at reset)."""

    def __init__(self, env: gym.Env, info_keys: Sequence[str]) -> None:
        super().__init__(env)
        self.info_keys = tuple(info_keys)

    def _convert(self, info: dict) -> dict:
        info = dict(info)
        for key in self.info_keys:
            info[key] = np.asarray(info.get(key, 0.0), dtype=np.float32).reshape(1)
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._convert(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._convert(info)


def to_torchrl_env(
    env: gym.Env,
    *,
    info_keys: Sequence[str] = ("success",),
    categorical_action_encoding: bool = False,
    device: str | torch.device = "cpu",
) -> EnvBase:
    """Wrap a gymnasium pixel env as a TorchRL ``GymWrapper`` that also reads ``info_keys`` each step."""
    wrapped = GymWrapper(
        ArrayInfo(env, info_keys) if info_keys else env,
        categorical_action_encoding=categorical_action_encoding,
        device=device,
    )
    if info_keys:
        reader = default_info_dict_reader(
            list(info_keys), spec=[Unbounded((1,), dtype=torch.float32) for _ in info_keys]
        )
        wrapped.set_info_dict_reader(reader)
    return wrapped
