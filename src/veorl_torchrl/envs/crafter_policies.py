"""Scripted Crafter agents: a BFS subgoal planner, its epsilon-random medium, an achievement hunter, random.

The planner reads the Crafter world (material and object maps) through the ``CrafterPixels`` env given to
``reset(env, rng)``. For a subgoal such as "collect wood" it runs a breadth-first search over walkable cells
(grass, sand, path; never lava, never cells holding a creature) to the nearest cell next to the target material,
walks there, turns to face the target (a move towards a non-walkable cell only turns the player) and interacts.
Subgoals chain through their requirements: ``collect_stone`` needs a wooden pickaxe, which needs a table nearby
and wood, and the table needs wood. When no target is reachable the agent explores in a straight line.

Recipes (``make_crafter_policy(task, recipe)``):

* ``expert``: the planner for the task with ``epsilon = EXPERT_EPSILON`` random actions.
* ``medium``: the planner with a per-task ``epsilon`` (``MEDIUM_EPSILON``, 0.79-0.94) calibrated to about 40 %
  success at the tasks' default ``count`` targets within the 1000-step limit (measurements in
  ``MEDIUM_CALIBRATION``). The success rate varies by about +-0.1 between sets of 40 world seeds. Failures are
  deaths, mostly in the first night (around step 150-200: zombies, and random ``sleep`` actions in the dark); an
  agent that is that random never reaches the time limit. The expert (``epsilon = 0.05``) succeeds in 97-100 %
  of the episodes within 10-35 steps, uniform random play in 0-7 %.
* ``random``: uniform actions (``RandomPolicy``).

For source videos, ``CrafterAchievementHunter`` cycles through ``HUNTER_SUBGOALS``, giving each a step budget,
and ``CrafterExplorer`` walks in straight lines and hits whatever it faces.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import crafter
import gymnasium as gym
import numpy as np

from veorl_torchrl.envs.behavior import RECIPES, BehaviorPolicy, RandomPolicy
from veorl_torchrl.envs.crafter import CRAFTER_ACTIONS, CRAFTER_TASKS

__all__ = [
    "CRAFTER_RECIPES",
    "EXPERT_EPSILON",
    "HUNTER_SUBGOALS",
    "MEDIUM_CALIBRATION",
    "MEDIUM_EPSILON",
    "SUBGOALS",
    "CrafterAchievementHunter",
    "CrafterExplorer",
    "CrafterPlanner",
    "CrafterScriptedAgent",
    "make_crafter_policy",
]

CRAFTER_RECIPES = RECIPES
EXPERT_EPSILON = 0.05
MEDIUM_EPSILON: dict[str, float] = {
    "harvest_log": 0.85,
    "harvest_water": 0.935,
    "harvest_sand": 0.84,
    "cobblestone": 0.79,
    "place_table": 0.94,
}
"""Per-task random-action rate of the ``medium`` recipe (calibrated at the tasks' default counts)."""
MEDIUM_CALIBRATION: dict[str, dict[str, float]] = {
    # success/episodes: medium at exactly MEDIUM_EPSILON[task]; pooled: all medium episodes within +-0.01 of it;
    # fit_epsilon: a logistic fit of success on epsilon over all calibration episodes, read at 0.4;
    # expert/random: success of epsilon=0.05 and of uniform random actions over 30 episodes (seeds 100-129).
    "harvest_log": {
        "success": 0.38,
        "episodes": 178,
        "pooled": 0.38,
        "pooled_episodes": 178,
        "fit_epsilon": 0.845,
        "expert": 1.0,
        "random": 0.0,
    },
    "harvest_water": {
        "success": 0.30,
        "episodes": 60,
        "pooled": 0.37,
        "pooled_episodes": 170,
        "fit_epsilon": 0.934,
        "expert": 1.0,
        "random": 0.067,
    },
    "harvest_sand": {
        "success": 0.50,
        "episodes": 40,
        "pooled": 0.38,
        "pooled_episodes": 138,
        "fit_epsilon": 0.839,
        "expert": 1.0,
        "random": 0.0,
    },
    "cobblestone": {
        "success": 0.45,
        "episodes": 60,
        "pooled": 0.41,
        "pooled_episodes": 140,
        "fit_epsilon": 0.793,
        "expert": 0.967,
        "random": 0.0,
    },
    "place_table": {
        "success": 0.38,
        "episodes": 90,
        "pooled": 0.41,
        "pooled_episodes": 178,
        "fit_epsilon": 0.938,
        "expert": 1.0,
        "random": 0.0,
    },
}
"""Measured success rates of ``medium`` (1000-step limit, termination on success; see the module docstring)."""

SUBGOALS = (
    "collect_wood",
    "collect_drink",
    "collect_sapling",
    "collect_stone",
    "collect_coal",
    "place_table",
    "place_stone",
    "place_plant",
    "make_wood_pickaxe",
    "make_wood_sword",
)
"""Achievements the planner can pursue."""
HUNTER_SUBGOALS = (
    "collect_wood",
    "place_table",
    "make_wood_pickaxe",
    "collect_sapling",
    "place_plant",
    "collect_drink",
    "collect_stone",
    "place_stone",
    "make_wood_sword",
    "collect_coal",
)
"""The achievement hunter's subgoal cycle."""

_ACTION = {name: index for index, name in enumerate(CRAFTER_ACTIONS)}
_MOVES = {(-1, 0): _ACTION["move_left"], (1, 0): _ACTION["move_right"], (0, -1): _ACTION["move_up"]}
_MOVES[(0, 1)] = _ACTION["move_down"]
_DIRECTIONS = tuple(_MOVES)
_COLLECT_MATERIAL = {"collect_wood": "tree", "collect_drink": "water", "collect_sapling": "grass"}
_COLLECT_MATERIAL.update(collect_stone="stone", collect_coal="coal")


class CrafterPlanner:
    """One greedy step of the BFS subgoal planner on a ``CrafterPixels`` env's world.

    Args:
        env: A ``CrafterPixels`` env (after ``reset``), or a wrapper of one.
        rng: Random generator for exploration.
    """

    def __init__(self, env: gym.Env, rng: np.random.Generator) -> None:
        self.env = env.unwrapped
        if not hasattr(self.env, "world") or not hasattr(self.env, "player"):
            raise TypeError(f"CrafterPlanner needs a CrafterPixels env, got {type(self.env).__name__}")
        self.rng = rng
        self._explore_dir = _DIRECTIONS[int(rng.integers(4))]
        self._explore_left = 0

    # -- world queries -------------------------------------------------------------------------------------------

    def _maps(self) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
        world = self.env.world
        return world._mat_map, world._obj_map, world._mat_ids

    def _material_mask(self, names: Sequence[str]) -> np.ndarray:
        mat, _, ids = self._maps()
        known = [ids[n] for n in names if n in ids]
        return np.isin(mat, known) if known else np.zeros(mat.shape, dtype=bool)

    def _facing(self) -> tuple[tuple[int, int], str | None, Any]:
        player = self.env.player
        target = (int(player.pos[0] + player.facing[0]), int(player.pos[1] + player.facing[1]))
        material, obj = self.env.world[target]
        return target, material, obj

    def _table_nearby(self) -> bool:
        nearby, _ = self.env.world.nearby(self.env.player.pos, 1)
        return "table" in nearby

    # -- movement ------------------------------------------------------------------------------------------------

    def _bfs_step(self, goal: np.ndarray, max_steps: int = 10_000) -> int | None:
        """First move of a shortest walkable path from the player to a ``goal`` cell (``None``: unreachable)."""
        _, obj, _ = self._maps()
        walkable = self._material_mask(crafter.constants.walkable) & (obj == 0)
        start = tuple(int(c) for c in self.env.player.pos)
        width, height = walkable.shape
        first: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
        queue: deque[tuple[int, int]] = deque([start])
        while queue and len(first) < max_steps:
            cell = queue.popleft()
            if goal[cell]:
                move = first[cell]
                return None if move is None else _MOVES[move]
            for d in _DIRECTIONS:
                nxt = (cell[0] + d[0], cell[1] + d[1])
                if 0 <= nxt[0] < width and 0 <= nxt[1] < height and nxt not in first and walkable[nxt]:
                    first[nxt] = d if first[cell] is None else first[cell]
                    queue.append(nxt)
        return None

    def explore(self) -> int:
        """Walk in a straight line for a few steps, then pick a new random direction; never step into lava."""
        player, world = self.env.player, self.env.world
        for _ in range(8):
            ahead = (int(player.pos[0] + self._explore_dir[0]), int(player.pos[1] + self._explore_dir[1]))
            if self._explore_left > 0 and world[ahead][0] != "lava":
                break
            self._explore_dir = _DIRECTIONS[int(self.rng.integers(4))]
            self._explore_left = int(self.rng.integers(4, 12))
        else:
            return _ACTION["noop"]
        self._explore_left -= 1
        return _MOVES[self._explore_dir]

    def _adjacent_to(self, mask: np.ndarray) -> np.ndarray:
        near = np.zeros_like(mask)
        near[1:, :] |= mask[:-1, :]
        near[:-1, :] |= mask[1:, :]
        near[:, 1:] |= mask[:, :-1]
        near[:, :-1] |= mask[:, 1:]
        return near

    def _act_on(self, materials: Sequence[str], action: str, *, free: bool = False) -> int:
        """Face a cell of ``materials`` (without a creature on it when ``free``) and do ``action``."""
        _, material, obj = self._facing()
        if material in materials and not (free and obj is not None):
            return _ACTION[action]
        player, world = self.env.player, self.env.world
        for d in _DIRECTIONS:
            material, obj = world[(int(player.pos[0] + d[0]), int(player.pos[1] + d[1]))]
            if material in materials and not (free and obj is not None):
                return _MOVES[d]  # turns towards a non-walkable target; steps onto a walkable one
        move = self._bfs_step(self._adjacent_to(self._material_mask(materials)))
        return self.explore() if move is None else move

    # -- subgoals ------------------------------------------------------------------------------------------------

    def act(self, subgoal: str) -> int:
        """The next action towards unlocking ``subgoal`` (one of ``SUBGOALS``)."""
        inventory = self.env.player.inventory
        if subgoal in ("collect_stone", "collect_coal") and inventory["wood_pickaxe"] < 1:
            return self.act("make_wood_pickaxe")
        if subgoal in _COLLECT_MATERIAL:
            return self._act_on([_COLLECT_MATERIAL[subgoal]], "do", free=subgoal == "collect_sapling")
        if subgoal == "place_table":
            if inventory["wood"] < crafter.constants.place["table"]["uses"]["wood"]:
                return self.act("collect_wood")
            return self._act_on(crafter.constants.place["table"]["where"], "place_table", free=True)
        if subgoal == "place_stone":
            if inventory["stone"] < 1:
                return self.act("collect_stone")
            return self._act_on(crafter.constants.place["stone"]["where"], "place_stone", free=True)
        if subgoal == "place_plant":
            if inventory["sapling"] < 1:
                return self.act("collect_sapling")
            return self._act_on(["grass"], "place_plant", free=True)
        if subgoal in ("make_wood_pickaxe", "make_wood_sword"):
            need = crafter.constants.make[subgoal[len("make_") :]]["uses"]["wood"]
            if self._table_nearby():
                return _ACTION[subgoal] if inventory["wood"] >= need else self.act("collect_wood")
            table_cost = crafter.constants.place["table"]["uses"]["wood"]
            near_table = self._adjacent_to(self._material_mask(["table"]))
            move = self._bfs_step(near_table, max_steps=120) if near_table.any() else None
            if move is not None:
                return move
            return self.act("place_table") if inventory["wood"] >= table_cost + need else self.act("collect_wood")
        raise ValueError(f"unknown subgoal {subgoal!r}; choose one of {SUBGOALS}")


class CrafterScriptedAgent:
    """The BFS planner pursuing the env's task, with ``epsilon`` uniform random actions.

    Args:
        epsilon: Probability of a uniform random action at each step.
    """

    def __init__(self, *, epsilon: float = EXPERT_EPSILON) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
        self.epsilon = float(epsilon)
        self._planner: CrafterPlanner | None = None
        self._rng: np.random.Generator | None = None
        self._subgoal = ""

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        self._planner = CrafterPlanner(env, rng)
        self._rng = rng
        self._subgoal = self._planner.env.achievement
        return {"epsilon": self.epsilon}

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        if self._planner is None or self._rng is None:
            raise RuntimeError("CrafterScriptedAgent.reset(env, rng) must be called before the first action")
        if self.epsilon > 0 and self._rng.random() < self.epsilon:
            return int(self._rng.integers(len(CRAFTER_ACTIONS)))
        return self._planner.act(self._subgoal)


class CrafterAchievementHunter:
    """Cycles through subgoals, pursuing each for at most ``budget`` steps or until it unlocks once more.

    Args:
        subgoals: The cycle (a subset of ``SUBGOALS``); the starting point is drawn per episode.
        budget: Steps per subgoal before moving on.
        epsilon: Probability of a uniform random action at each step.
    """

    def __init__(self, *, subgoals: Sequence[str] = HUNTER_SUBGOALS, budget: int = 60, epsilon: float = 0.2) -> None:
        unknown = [s for s in subgoals if s not in SUBGOALS]
        if unknown or not subgoals:
            raise ValueError(f"subgoals must be a non-empty subset of {SUBGOALS}, got unknown {unknown}")
        if budget < 1 or not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"need budget >= 1 and epsilon in [0, 1], got budget={budget!r}, epsilon={epsilon!r}")
        self.subgoals = tuple(subgoals)
        self.budget = int(budget)
        self.epsilon = float(epsilon)
        self._planner: CrafterPlanner | None = None
        self._rng: np.random.Generator | None = None
        self._index = 0
        self._left = 0
        self._start_count = 0

    def _begin(self, index: int) -> None:
        self._index = index % len(self.subgoals)
        self._left = self.budget
        self._start_count = self._planner.env.player.achievements[self.subgoals[self._index]]

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        self._planner = CrafterPlanner(env, rng)
        self._rng = rng
        start = int(rng.integers(len(self.subgoals)))
        self._begin(start)
        return {"epsilon": self.epsilon, "first_subgoal": self.subgoals[start]}

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        if self._planner is None or self._rng is None:
            raise RuntimeError("CrafterAchievementHunter.reset(env, rng) must be called before the first action")
        subgoal = self.subgoals[self._index]
        if self._left <= 0 or self._planner.env.player.achievements[subgoal] > self._start_count:
            self._begin(self._index + 1)
            subgoal = self.subgoals[self._index]
        self._left -= 1
        if self.epsilon > 0 and self._rng.random() < self.epsilon:
            return int(self._rng.integers(len(CRAFTER_ACTIONS)))
        return self._planner.act(subgoal)


class CrafterExplorer:
    """Walks in straight lines (random direction and length), hits what it faces, with random actions.

    Args:
        do_prob: Probability of ``do`` when facing a non-walkable material or a creature.
        epsilon: Probability of a uniform random action at each step.
    """

    def __init__(self, *, do_prob: float = 0.5, epsilon: float = 0.1) -> None:
        if not (0.0 <= do_prob <= 1.0 and 0.0 <= epsilon <= 1.0):
            raise ValueError(f"do_prob and epsilon must be in [0, 1], got do_prob={do_prob!r}, epsilon={epsilon!r}")
        self.do_prob = float(do_prob)
        self.epsilon = float(epsilon)
        self._planner: CrafterPlanner | None = None
        self._rng: np.random.Generator | None = None

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        self._planner = CrafterPlanner(env, rng)
        self._rng = rng
        return {"epsilon": self.epsilon}

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        if self._planner is None or self._rng is None:
            raise RuntimeError("CrafterExplorer.reset(env, rng) must be called before the first action")
        if self.epsilon > 0 and self._rng.random() < self.epsilon:
            return int(self._rng.integers(len(CRAFTER_ACTIONS)))
        _, material, obj = self._planner._facing()
        blocked = obj is not None or material not in crafter.constants.walkable
        if blocked and material != "lava" and self._rng.random() < self.do_prob:
            return _ACTION["do"]
        return self._planner.explore()


def make_crafter_policy(task: str, recipe: str) -> BehaviorPolicy:
    """A behaviour policy for a ``make_crafter_gym(task)`` env.

    Args:
        task: A key of ``CRAFTER_TASKS`` (selects the medium ``epsilon``).
        recipe: One of ``CRAFTER_RECIPES``: ``expert``, ``medium`` or ``random``.

    Returns:
        A fresh policy; call ``reset(env, rng)`` after each ``env.reset()``.
    """
    if task not in CRAFTER_TASKS:
        raise ValueError(f"unknown Crafter task {task!r}; choose one of {sorted(CRAFTER_TASKS)}")
    if recipe == "expert":
        return CrafterScriptedAgent(epsilon=EXPERT_EPSILON)
    if recipe == "medium":
        return CrafterScriptedAgent(epsilon=MEDIUM_EPSILON[task])
    if recipe == "random":
        return RandomPolicy()
    raise ValueError(f"unknown Crafter recipe {recipe!r}; choose one of {CRAFTER_RECIPES}")
