"""Run one episode of a gymnasium pixel env with a behaviour policy and record it in the episode format.

Used by dataset collection (target episodes with actions and rewards) and by the source-clip builder (which
keeps only the frames). Seeds are derived per episode from ``(seed, index)``, so an episode's content does not
depend on how many workers collected the dataset or whether collection was resumed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from veorl_torchrl.envs.behavior import BehaviorPolicy

__all__ = ["episode_seeds", "run_episode"]

FrameTransform = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def episode_seeds(seed: int, index: int) -> tuple[int, np.random.Generator]:
    """``(env_seed, policy_rng)`` of episode ``index`` of a dataset collected with ``seed``."""
    sequence = np.random.SeedSequence([seed, index])
    env_seed = int(sequence.generate_state(1, dtype=np.uint32)[0])
    return env_seed, np.random.default_rng(sequence.spawn(1)[0])


def _pixels(obs: dict[str, np.ndarray], origin: str) -> np.ndarray:
    if not isinstance(obs, dict) or "pixels" not in obs:
        raise TypeError(f"{origin}: observations must be a dict with a 'pixels' entry, got {type(obs).__name__}.")
    frame = np.asarray(obs["pixels"])
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[0] != 3:
        raise ValueError(f"{origin}: obs['pixels'] must be uint8 (3, H, W), got {frame.dtype} {frame.shape}.")
    return frame


def _executable(action: Any, space: gym.Space) -> Any:
    """The action as the env executes it: continuous actions clipped to the bounds (what gets recorded)."""
    if isinstance(space, gym.spaces.Box):
        return np.clip(np.asarray(action, dtype=space.dtype), space.low, space.high)
    return action


def _encode_action(action: Any, space: gym.Space) -> np.ndarray:
    if isinstance(space, gym.spaces.Discrete):
        onehot = np.zeros(space.n, dtype=np.float32)
        onehot[int(action) - int(space.start)] = 1.0
        return onehot
    return np.asarray(action, dtype=np.float32).reshape(space.shape)


def run_episode(
    env: gym.Env,
    policy: BehaviorPolicy,
    *,
    env_seed: int,
    rng: np.random.Generator,
    max_steps: int | None = None,
    frame_transform: FrameTransform | None = None,
    labels: bool = True,
    origin: str = "env",
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Roll ``policy`` in ``env`` until the episode ends (or ``max_steps`` steps).

    Args:
        env: a pixel env (``obs["pixels"]`` uint8 ``(3, H, W)``).
        policy: a :class:`~veorl_torchrl.envs.behavior.BehaviorPolicy`; ``reset(env, rng)`` is called after
            ``env.reset(seed=env_seed)``.
        env_seed, rng: from :func:`episode_seeds`.
        max_steps: stop after this many steps (the clip is then truncated, ``is_terminal`` stays false).
        frame_transform: applied to each frame (``(3, H, W)`` uint8, rng) before recording (source looks).
        labels: record actions, rewards and flags (target episodes); False keeps ``image``/``is_first`` only.
        origin: name used in error messages.

    Returns:
        ``(episode, stats)``: the arrays in the layout of :mod:`veorl_torchrl.data.episodes` (images
        ``(T+1, H, W, 3)``) and ``{"env_seed", "length", "return", "success", "terminated", "policy"}``.
    """
    obs, info = env.reset(seed=env_seed)
    policy_params = policy.reset(env, rng)
    # Row 0 has no action, no reward and no success: nothing has been done yet.
    frames, actions, rewards, success, crashed = [], [], [0.0], [0.0], []
    terminated = truncated = False
    has_success = "success" in info
    while not (terminated or truncated) and (max_steps is None or len(actions) < max_steps):
        frame = _pixels(obs, origin)
        frames.append(frame_transform(frame, rng) if frame_transform is not None else frame)
        action = _executable(policy(obs, info), env.action_space)
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append(_encode_action(action, env.action_space))
        rewards.append(float(reward))
        has_success = has_success or "success" in info
        success.append(float(info.get("success", 0.0)))
        if "crashed" in info:
            crashed.append(float(info["crashed"]))
    frame = _pixels(obs, origin)
    frames.append(frame_transform(frame, rng) if frame_transform is not None else frame)
    rows = len(frames)
    image = np.stack(frames).transpose(0, 2, 3, 1)
    is_first = np.zeros(rows, dtype=bool)
    is_first[0] = True
    episode: dict[str, np.ndarray] = {"image": image, "is_first": is_first}
    stats: dict[str, Any] = {
        "env_seed": env_seed,
        "length": rows - 1,
        "return": float(np.sum(rewards)),
        "success": bool(np.any(np.asarray(success) > 0)) if has_success else None,
        "terminated": bool(terminated),
        "policy": policy_params,
    }
    if crashed:
        stats["crashed"] = bool(np.any(np.asarray(crashed) > 0))
    if not labels:
        return episode, stats
    action_dim = actions[0].shape[0] if actions else int(np.prod(getattr(env.action_space, "shape", ()) or (1,)))
    action_rows = np.zeros((rows, action_dim), dtype=np.float32)
    if actions:
        action_rows[1:] = np.stack(actions)
    is_last = np.zeros(rows, dtype=bool)
    is_last[-1] = True
    is_terminal = np.zeros(rows, dtype=bool)
    is_terminal[-1] = bool(terminated)
    episode.update(
        action=action_rows,
        reward=np.asarray(rewards, dtype=np.float32),
        discount=1.0 - is_terminal.astype(np.float32),
        is_last=is_last,
        is_terminal=is_terminal,
    )
    if has_success:
        episode["success"] = np.asarray(success, dtype=np.float32)
    return episode, stats
