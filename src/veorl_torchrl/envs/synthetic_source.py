"""Source scenes of the ``synthetic`` benchmark: the shifted look, competent behaviour, and a random control.

The source domain is :data:`~veorl_torchrl.testing.synthetic.SOURCE_STYLE` (a larger yellow disc on khaki, a
magenta goal marker; the target is an orange square on navy), with the same dynamics and episode length as
``synthetic/reach``. Two scene sets (``SourceScene.info["scene_set"]``, see
:func:`veorl_torchrl.collection.source_set.build_source_set`):

* ``default`` (what ``veorl make_source benchmark=synthetic`` builds): ``synthetic/source/expert``, the
  goal-seeking expert with a little noise (:class:`~veorl_torchrl.envs.synthetic_policies.SyntheticReachPolicy`):
  the competent behaviour the videos are meant to carry to the target task;
* ``control`` (``scenes=control``): ``synthetic/source/random``, uniform random actions in the same shifted
  domain, for the control experiment "do videos help because of their behaviour, or only because there are more
  frames of the world?".

Both expose the object's position (``hidden_position``) for the hidden side files.
"""

from __future__ import annotations

from functools import partial

from veorl_torchrl.envs.behavior import RandomPolicy, SourceScene
from veorl_torchrl.envs.synthetic import MAX_EPISODE_STEPS, SyntheticReach
from veorl_torchrl.envs.synthetic_policies import EXPERT_ACTION_NOISE_STD, SyntheticReachPolicy

__all__ = ["SOURCE_SEED_OFFSET", "synthetic_source_scenes"]

SOURCE_SEED_OFFSET = 10**6
"""Added to the source seeds, so source goal sequences differ from target ones with the same seed."""


def _make_env(seed: int, *, image_size: int, max_episode_steps: int) -> SyntheticReach:
    return SyntheticReach(
        seed=SOURCE_SEED_OFFSET + int(seed),
        image_size=image_size,
        style="source",
        max_episode_steps=max_episode_steps,
    )


def synthetic_source_scenes(
    *,
    image_size: int = 64,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    action_noise_std: float = EXPERT_ACTION_NOISE_STD,
) -> list[SourceScene]:
    """The source scenes of the synthetic benchmark: the expert (``default`` set) and random (``control`` set).

    Args:
        image_size: Side of the square frames.
        max_episode_steps: Episode length of the source scenes (a clip is at most this many steps).
        action_noise_std: Action noise of the source expert.

    Returns:
        ``synthetic/source/expert`` (scene set ``default``) and ``synthetic/source/random`` (scene set
        ``control``); ``info`` gives the look, the behaviour and the scene set.
    """
    make_env = partial(_make_env, image_size=image_size, max_episode_steps=max_episode_steps)
    common = {
        "style": "source",
        "image_size": image_size,
        "seed_offset": SOURCE_SEED_OFFSET,
        "hidden_position": SyntheticReach.hidden_position_name,
    }
    return [
        SourceScene(
            name="synthetic/source/expert",
            make_env=make_env,
            make_policy=partial(SyntheticReachPolicy, action_noise_std=action_noise_std),
            info={**common, "behaviour": f"goal-seeking expert, action noise std {action_noise_std}"},
        ),
        SourceScene(
            name="synthetic/source/random",
            make_env=make_env,
            make_policy=RandomPolicy,
            info={**common, "behaviour": "uniform random actions", "scene_set": "control"},
        ),
    ]
