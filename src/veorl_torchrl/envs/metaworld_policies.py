"""Scripted Meta-World behaviour policies: expert, "medium" (perception-noise expert) and random.

The medium recipe makes mostly purposeful behaviour that often fails, like a half-trained agent: each
episode draws one constant offset ``delta ~ N(0, sigma^2)`` on what the expert believes about the object
poses (``obs[4:18]``) and the goal (``obs[36:39]``), and every action gets Gaussian noise:
``a = clip(expert(state + delta) + N(0, noise^2), -1, 1)``. Misses are systematic (the arm reaches beside the
handle), so returns are bimodal. ``sigma`` is calibrated per task (:data:`MEDIUM_OBS_OFFSET_STD`, made with
:func:`calibrate_obs_offset_std`) so that about 40% of episodes succeed.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import warnings  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from metaworld.policies import ENV_POLICY_MAP  # noqa: E402

from veorl_torchrl.envs.behavior import RECIPES, BehaviorPolicy, RandomPolicy, run_episodes  # noqa: E402
from veorl_torchrl.envs.metaworld import MetaWorldPixels, resolve_task  # noqa: E402

__all__ = [
    "MEDIUM_ACTION_NOISE_STD",
    "MEDIUM_OBS_OFFSET_STD",
    "RECIPES",
    "CalibrationResult",
    "MetaWorldScriptedPolicy",
    "calibrate_obs_offset_std",
    "candidate_seed",
    "evaluate_state_only",
    "make_metaworld_policy",
]


MEDIUM_ACTION_NOISE_STD = 0.3
"""Per-step Gaussian action noise of the medium recipe."""

MEDIUM_OBS_OFFSET_STD: dict[str, float] = {
    "button-press": 0.0517,
    "drawer-open": 0.0526,
    "handle-pull": 0.0265,
    "handle-press": 0.0991,
    "plate-slide": 0.0326,
    "coffee-push": 0.0181,
}
"""Per-task offset std ``sigma`` of the medium recipe (episode success about 0.4 with 0.3 action noise).

Made by ``benchmarks/calibrate_metaworld_medium.py`` (:func:`calibrate_obs_offset_std`, base seed 0, 30
episodes per candidate; coffee-push 60) and checked on fresh episodes (env seed ``s``, policy RNGs
``[s, i]``). Success rate on 40 episodes with s=1000 / 80 episodes with s=2000, in the order above:
0.325 / 0.300, 0.325 / 0.338, 0.325 / 0.388, 0.425 / 0.375, 0.375 / 0.362, 0.475 / 0.550.
"""

# State slices the offset is added to: object positions and quaternions, and the goal.
_OFFSET_SLICES = (slice(4, 18), slice(36, 39))
_OFFSET_DIM = sum(s.stop - s.start for s in _OFFSET_SLICES)


def _silence_expert_warnings() -> None:
    # The scripted experts' move() warns at almost every step when |response| > 1 (the env clips anyway).
    # Re-inserted at each episode start, so it survives warning-filter resets such as pytest's per-test ones.
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high", category=UserWarning)


class MetaWorldScriptedPolicy:
    """Meta-World's scripted expert with a per-episode perception offset and per-step action noise.

    Implements :class:`~veorl_torchrl.envs.behavior.BehaviorPolicy`. With both stds at 0 it is the expert.

    Args:
        task: Task name, with or without ``-v3``.
        obs_offset_std: Std of the per-episode offset on ``obs[4:18]`` and ``obs[36:39]``.
        action_noise_std: Std of the per-step Gaussian action noise.
    """

    def __init__(self, task: str, *, obs_offset_std: float = 0.0, action_noise_std: float = 0.0) -> None:
        for name, value in (("obs_offset_std", obs_offset_std), ("action_noise_std", action_noise_std)):
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"MetaWorldScriptedPolicy: {name} must be a finite value >= 0, got {value!r}")
        self.task = resolve_task(task)
        self.obs_offset_std = float(obs_offset_std)
        self.action_noise_std = float(action_noise_std)
        self._expert = ENV_POLICY_MAP[self.task]()
        self._offset = np.zeros(_OFFSET_DIM)
        self._rng: np.random.Generator | None = None

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        """Draw this episode's perception offset from ``rng`` (kept for the action noise too).

        Returns:
            JSON-serialisable per-episode parameters: both stds and the drawn offset.
        """
        _silence_expert_warnings()
        self._rng = rng
        if self.obs_offset_std > 0:
            self._offset = rng.normal(0.0, self.obs_offset_std, size=_OFFSET_DIM)
        else:
            self._offset = np.zeros(_OFFSET_DIM)
        return {
            "obs_offset_std": self.obs_offset_std,
            "action_noise_std": self.action_noise_std,
            "obs_offset": [float(x) for x in self._offset],
        }

    def __call__(self, obs: dict[str, np.ndarray] | np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Return ``clip(expert(state + offset) + noise, -1, 1)`` as float32, from ``obs["state"]``."""
        if self._rng is None:
            raise RuntimeError("MetaWorldScriptedPolicy.reset(env, rng) must be called before the first action")
        state = obs["state"] if isinstance(obs, dict) else obs
        state = np.array(state, dtype=np.float64)
        if state.shape != (39,):
            raise ValueError(
                f"MetaWorldScriptedPolicy needs the 39-d goal-observable state in obs['state'], got shape "
                f"{state.shape}; build the env with MetaWorldPixels / make_metaworld_gym"
            )
        if self.obs_offset_std > 0:
            start = 0
            for s in _OFFSET_SLICES:
                n = s.stop - s.start
                state[s] += self._offset[start : start + n]
                start += n
        action = np.asarray(self._expert.get_action(state), dtype=np.float64)
        if self.action_noise_std > 0:
            action = action + self._rng.normal(0.0, self.action_noise_std, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def make_metaworld_policy(task: str, recipe: str, *, obs_offset_std: float | None = None) -> BehaviorPolicy:
    """Build a behaviour policy for a Meta-World task from a recipe name.

    Args:
        task: Task name, with or without ``-v3``.
        recipe: ``"expert"`` (no noise), ``"medium"`` (calibrated offset std + 0.3 action noise) or
            ``"random"`` (uniform actions).
        obs_offset_std: Override the medium recipe's offset std (needed for tasks outside the calibrated table).

    Returns:
        The policy.

    Raises:
        ValueError: For an unknown recipe or task, or a medium policy for a task without a calibrated std.
    """
    if recipe not in RECIPES:
        raise ValueError(f"unknown Meta-World behaviour recipe {recipe!r}; choose one of {list(RECIPES)}")
    name = resolve_task(task)
    if recipe == "random":
        return RandomPolicy()
    if recipe == "expert":
        return MetaWorldScriptedPolicy(name)
    short = name.removesuffix("-v3")
    if obs_offset_std is None:
        if short not in MEDIUM_OBS_OFFSET_STD:
            raise ValueError(
                f"no calibrated medium obs_offset_std for task {short!r} (calibrated: "
                f"{sorted(MEDIUM_OBS_OFFSET_STD)}); pass obs_offset_std=..., e.g. from "
                f"calibrate_obs_offset_std({short!r})"
            )
        obs_offset_std = MEDIUM_OBS_OFFSET_STD[short]
    return MetaWorldScriptedPolicy(name, obs_offset_std=obs_offset_std, action_noise_std=MEDIUM_ACTION_NOISE_STD)


def evaluate_state_only(
    task: str,
    policy: BehaviorPolicy,
    *,
    episodes: int,
    seed: int,
    max_episode_steps: int = 500,
    progress: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll ``policy`` in a state-only Meta-World env (no rendering) and return per-episode success and return.

    The env is seeded with ``seed`` (its goal sequence follows from it) and episode ``i``'s policy RNG is
    ``np.random.default_rng([seed, i])``, so two calls with the same seed use the same goals and noise draws.

    Args:
        task: Task name.
        policy: The behaviour policy (gets ``{"state": s}`` observations).
        episodes: Number of episodes.
        seed: Seed of the env and of the per-episode policy RNGs.
        max_episode_steps: Episode length.
        progress: Optional tqdm bar, advanced once per episode.

    Returns:
        ``(success, returns)``: float arrays of shape ``(episodes,)``; success is 1 where any step succeeded.
    """
    env = MetaWorldPixels(task, seed=seed, render_pixels=False, max_episode_steps=max_episode_steps)
    return run_episodes(env, policy, episodes, seed, progress=progress)


@dataclass
class CalibrationResult:
    """The outcome of :func:`calibrate_obs_offset_std`.

    Attributes:
        task: The v3 task name.
        obs_offset_std: The chosen ``sigma`` (where the pooled logistic fit crosses the target).
        success_rate: Episode success rate of a fresh batch of episodes at ``obs_offset_std``.
        return_mean: Mean episode return of that batch.
        return_std: Std of the episode return of that batch.
        episodes: Episodes per candidate (and in the final batch).
        seed: Base seed; candidate ``k`` uses env seed :func:`candidate_seed` ``(seed, k)``.
        history: Every evaluated ``(sigma, success_rate)`` in order, the final batch last.
    """

    task: str
    obs_offset_std: float
    success_rate: float
    return_mean: float
    return_std: float
    episodes: int
    seed: int
    history: list[tuple[float, float]] = field(default_factory=list)


def candidate_seed(seed: int, index: int) -> int:
    """The env seed of the ``index``-th batch of a calibration with base ``seed`` (a 31-bit hash of both)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0] >> 1)


def _logistic_fit(sigmas: np.ndarray, wins: np.ndarray, counts: np.ndarray) -> tuple[float, float]:
    """Fit ``P(success) = sigmoid(a + b log(sigma))`` to binomial counts (Newton steps, a small ridge)."""
    x = np.stack([np.ones_like(sigmas), np.log(sigmas)], axis=1)
    coef = np.zeros(2)
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-(x @ coef)))
        grad = x.T @ (wins - counts * p) - 1e-3 * coef
        hess = (x * (counts * p * (1 - p))[:, None]).T @ x + 1e-3 * np.eye(2)
        step = np.linalg.solve(hess, grad)
        coef += step
        if np.abs(step).max() < 1e-8:
            break
    return float(coef[0]), float(coef[1])


def calibrate_obs_offset_std(
    task: str,
    *,
    target: float = 0.4,
    episodes: int = 30,
    seed: int = 0,
    action_noise_std: float = MEDIUM_ACTION_NOISE_STD,
    low: float = 0.0,
    high: float = 0.2,
    max_high: float = 1.0,
    iterations: int = 5,
    show_progress: bool = True,
) -> CalibrationResult:
    """Find the medium recipe's offset std ``sigma`` whose episode success rate is about ``target``.

    State-only rollouts (:func:`evaluate_state_only`), ``episodes`` per candidate, each candidate on fresh
    goals and noise (env seed :func:`candidate_seed` ``(seed, k)``): reusing one episode set would lock its
    sampling error into every candidate. ``high`` is doubled (up to ``max_high``) until its success rate is
    below ``target``, then ``iterations`` bisection steps narrow the bracket. Because each step only sees a
    noisy rate, ``sigma`` is finally read off a logistic fit ``P(success) = sigmoid(a + b log sigma)`` to all
    episodes of all candidates, and one more fresh batch at that ``sigma`` gives the reported statistics.

    Args:
        task: Task name.
        target: Wanted episode success rate.
        episodes: Episodes per candidate.
        seed: Base seed of the calibration episodes (check the result on other seeds).
        action_noise_std: Per-step action noise (the medium recipe's 0.3).
        low: Lower end of the bracket (success should be above ``target`` there).
        high: First upper end of the bracket.
        max_high: Largest upper end tried.
        iterations: Bisection midpoints.
        show_progress: Show a tqdm bar (one tick per episode).

    Returns:
        The :class:`CalibrationResult`.

    Raises:
        ValueError: If ``target`` is not in ``(0, 1)`` or ``episodes`` < 1.
    """
    from tqdm.auto import tqdm

    if not 0.0 < target < 1.0:
        raise ValueError(f"target must be a success rate in (0, 1), got {target!r}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    name = resolve_task(task)
    history: list[tuple[float, float]] = []
    bar = tqdm(desc=f"calibrate {name}", unit="ep", disable=not show_progress)

    def evaluate(sigma: float) -> tuple[float, np.ndarray]:
        policy = MetaWorldScriptedPolicy(name, obs_offset_std=sigma, action_noise_std=action_noise_std)
        env_seed = candidate_seed(seed, len(history))
        success, returns = evaluate_state_only(name, policy, episodes=episodes, seed=env_seed, progress=bar)
        rate = float(success.mean())
        history.append((sigma, rate))
        bar.set_postfix(sigma=f"{sigma:.4f}", success=f"{rate:.2f}")
        return rate, returns

    try:
        while evaluate(high)[0] > target and high < max_high:
            low, high = high, min(2 * high, max_high)
        for _ in range(iterations):
            mid = 0.5 * (low + high)
            if evaluate(mid)[0] > target:
                low = mid
            else:
                high = mid
        sigmas = np.array([s for s, _ in history])
        wins = np.array([r for _, r in history]) * episodes
        a, b = _logistic_fit(sigmas, wins, np.full(len(history), float(episodes)))
        if b < 0:
            best = float(np.exp((np.log(target / (1 - target)) - a) / b))
            best = float(np.clip(best, sigmas.min(), sigmas.max()))
        else:  # no decreasing trend in the data: fall back to the candidate closest to the target
            best = float(min(history, key=lambda h: abs(h[1] - target))[0])
        rate, returns = evaluate(best)
    finally:
        bar.close()
    return CalibrationResult(name, best, rate, float(returns.mean()), float(returns.std()), episodes, seed, history)
