"""Other Meta-World tasks, seen from other cameras in random colours, as action-free source-video scenes.

A stand-in for BridgeData-V2 clips: same robot, but other tasks (never the target tasks), other viewpoints
(``corner2`` / ``corner3``, flipped like the target's ``corner`` view) and materials and geoms tinted at random
each episode, driven by the scripted experts with some perception and action noise. The source-set builder
keeps only the pixels.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Sequence  # noqa: E402
from functools import partial  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from veorl_torchrl.envs.behavior import SourceScene  # noqa: E402
from veorl_torchrl.envs.hidden_position import with_hidden_position  # noqa: E402
from veorl_torchrl.envs.metaworld import CAMERAS, PAPER_TASKS, MetaWorldPixels, resolve_task  # noqa: E402
from veorl_torchrl.envs.metaworld_policies import MetaWorldScriptedPolicy  # noqa: E402

__all__ = [
    "END_EFFECTOR",
    "SOURCE_CAMERAS",
    "SOURCE_TASKS",
    "kitchen_end_effector",
    "metaworld_end_effector",
    "metaworld_source_scenes",
]

SOURCE_TASKS = ("reach", "push", "pick-place", "door-open", "window-open", "drawer-close", "faucet-open", "sweep-into")
"""Default source tasks: none of :data:`~veorl_torchrl.envs.metaworld.PAPER_TASKS`, all with scripted experts."""

SOURCE_CAMERAS = ("corner2", "corner3")
"""Default source viewpoints (the targets use ``corner``)."""


END_EFFECTOR = "end effector xyz (m)"


def metaworld_end_effector(env: gym.Env) -> np.ndarray:
    """The Sawyer's end-effector (TCP) position of a :class:`~veorl_torchrl.envs.metaworld.MetaWorldPixels` env."""
    return np.asarray(env.unwrapped_metaworld.tcp_center, dtype=np.float32)


def kitchen_end_effector(env: gym.Env) -> np.ndarray:
    """The Franka's ``end_effector`` site position of a Franka Kitchen pixel env."""
    return np.asarray(env._env.unwrapped.robot_env.data.site("end_effector").xpos, dtype=np.float32)


def _make_env(
    seed: int,
    *,
    task: str,
    camera: str,
    image_size: int,
    tint_strength: float,
    max_episode_steps: int,
) -> MetaWorldPixels:
    return MetaWorldPixels(
        task,
        seed=seed,
        image_size=image_size,
        camera_name=camera,
        flip=True,
        tint_strength=tint_strength,
        max_episode_steps=max_episode_steps,
    )


def metaworld_source_scenes(
    *,
    image_size: int = 64,
    exclude_tasks: Sequence[str] = PAPER_TASKS,
    tasks: Sequence[str] | None = None,
    cameras: Sequence[str] = SOURCE_CAMERAS,
    tint_strength: float = 0.5,
    obs_offset_std: float = 0.02,
    action_noise_std: float = 0.3,
    max_episode_steps: int = 500,
    kitchen: bool = True,
) -> list[SourceScene]:
    """One :class:`~veorl_torchrl.envs.behavior.SourceScene` per (task, camera) pair, plus Franka Kitchen play.

    Args:
        image_size: Side of the square frames.
        exclude_tasks: Tasks that must not appear (the target tasks; default the six paper tasks).
        tasks: Source tasks (default :data:`SOURCE_TASKS` minus ``exclude_tasks``); names may omit ``-v3``.
        cameras: Cameras to render from (default :data:`SOURCE_CAMERAS`).
        tint_strength: Per-episode random material tint in ``[0, 1]``.
        obs_offset_std: Perception-offset std of the scripted experts (see
            :class:`~veorl_torchrl.envs.metaworld_policies.MetaWorldScriptedPolicy`).
        action_noise_std: Per-step action noise of the scripted experts.
        max_episode_steps: Episode length.
        kitchen: Put the Franka Kitchen play scene first (another arm in another scene, the role BridgeData
            plays in the paper; :func:`~veorl_torchrl.envs.franka_kitchen.franka_kitchen_scene`).

    Returns:
        The scenes, named ``"metaworld/<task>/<camera>"`` (and ``"franka-kitchen/play"``). ``make_env(seed)``
        builds a fresh :class:`~veorl_torchrl.envs.metaworld.MetaWorldPixels`, ``make_policy()`` a fresh noisy
        expert.

    Raises:
        ValueError: If a requested task is excluded, a task or camera is unknown, or nothing is left.
    """
    excluded = {resolve_task(t) for t in exclude_tasks}
    if tasks is None:
        names = [resolve_task(t) for t in SOURCE_TASKS if resolve_task(t) not in excluded]
    else:
        names = [resolve_task(t) for t in tasks]
        clash = sorted(n for n in names if n in excluded)
        if clash:
            raise ValueError(
                f"tasks {clash} are in exclude_tasks (the target tasks must stay out of the source set); "
                "drop them from tasks, or pass exclude_tasks=() on purpose"
            )
    bad_cameras = [c for c in cameras if c not in CAMERAS]
    if bad_cameras:
        raise ValueError(f"unknown Meta-World cameras {bad_cameras}; choose from {list(CAMERAS)}")
    if not names or not cameras:
        raise ValueError(f"no source scenes left: tasks={names}, cameras={list(cameras)}")
    scenes = []
    for name in names:
        short = name.removesuffix("-v3")
        make_policy = partial(
            MetaWorldScriptedPolicy, name, obs_offset_std=obs_offset_std, action_noise_std=action_noise_std
        )
        for camera in cameras:
            make_env = partial(
                _make_env,
                task=name,
                camera=camera,
                image_size=image_size,
                tint_strength=tint_strength,
                max_episode_steps=max_episode_steps,
            )
            info = {
                "env": name,
                "camera": camera,
                "flip": True,
                "tint_strength": tint_strength,
                "policy": f"scripted expert, obs offset std {obs_offset_std}, action noise std {action_noise_std}",
                "image_size": image_size,
            }
            scene = SourceScene(
                name=f"metaworld/{short}/{camera}", make_env=make_env, make_policy=make_policy, info=info
            )
            scenes.append(with_hidden_position(scene, metaworld_end_effector, END_EFFECTOR))
    if kitchen:
        from veorl_torchrl.envs.franka_kitchen import franka_kitchen_scene

        kitchen_scene = franka_kitchen_scene(image_size=image_size)
        scenes.insert(0, with_hidden_position(kitchen_scene, kitchen_end_effector, END_EFFECTOR))
    return scenes
