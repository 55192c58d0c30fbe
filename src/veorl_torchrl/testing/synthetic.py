"""A procedural video world: a coloured object moving on a plain background, driven by 2-D velocity actions.

It is small and fast, yet real: the frames carry the information the world model has to learn. The object's
displacement between frames reveals the action, and its distance to a goal marker drawn in the frame gives the
reward. The behaviour that produces the actions has persistent segments (one of eight compass directions held
for several steps), so there are latent behaviours for the behaviour abstraction network to discover.

Dynamics (both domains): the object's centre ``p_t = clip(p_{t-1} + speed * image_size * a_t)``, clipped so the
object stays inside the frame; ``a_t`` in ``[-1, 1]^2`` is ``(dx, dy)``, x along the image width (columns) and y
along its height (rows, downward). Reward on arriving at frame ``t``: ``-||p_t - goal|| / image_size``.

* Target domain (:data:`TARGET_STYLE`): an orange square (side a quarter of the frame's) on a navy background,
  a green goal marker; sequences with pixels, actions, rewards (:func:`target_batch`).
* Source domain (:data:`SOURCE_STYLE`): a larger yellow disc on a khaki background, a magenta goal marker, the
  same kind of motion; action-free clips with pixels only (:func:`source_batch`).

Speed: frames are drawn by copying a per-episode background and compositing the object inside a small patch
around it, so ``target_batch(16, 200)`` of 64x64 frames takes about 0.2 s on two CPU cores.

Sequences use the DreamerV2 layout of :mod:`veorl_torchrl.data.keys`: row ``t`` holds frame ``o_t``, the action
``a_t`` that produced it (zero at ``t = 0``), the reward received on arriving at it (zero at ``t = 0``) and
``is_init`` (true at ``t = 0`` only). Everything is drawn from one ``torch.Generator``, so a seed fixes a batch.

Examples:
    >>> td = target_batch(4, 10, image_size=32, seed=0)
    >>> td["pixels"].shape, td["pixels"].dtype, td["action"].shape
    (torch.Size([4, 10, 3, 32, 32]), torch.uint8, torch.Size([4, 10, 2]))
    >>> sorted(veorl_batch(2, 8, 16, 6, image_size=32, seed=0).keys())
    ['source', 'target', 'target_window']
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict
from torch import Tensor

from veorl_torchrl.data import keys

__all__ = [
    "POSITION",
    "SOURCE_STYLE",
    "TARGET_STYLE",
    "WorldStyle",
    "random_actions",
    "render_frames",
    "rollout",
    "smooth_actions",
    "source_batch",
    "target_batch",
    "veorl_batch",
]

Seed = int | torch.Generator | None
POSITION = "position"
"""Key of the object centres ``[B, T, 2]`` that ``return_positions=True`` adds (pixel units, ``(x, y)``)."""
Policy = Literal["smooth", "random"] | Tensor


@dataclass(frozen=True)
class WorldStyle:
    """Look and motion of one domain.

    Attributes:
        background, object_color, goal_color: RGB colours in ``0..255``.
        shape: ``"square"`` or ``"circle"`` (the moving object).
        object_size: side (square) or diameter (circle) as a fraction of the image size.
        goal_size: side of the square goal marker as a fraction of the image size (at least 2 pixels).
        speed: displacement per step at ``|a| = 1``, as a fraction of the image size.
    """

    background: tuple[int, int, int]
    object_color: tuple[int, int, int]
    goal_color: tuple[int, int, int]
    shape: Literal["square", "circle"]
    object_size: float
    goal_size: float = 1.0 / 16.0
    speed: float = 1.0 / 16.0

    def half_extent(self, image_size: int) -> float:
        """Half the object's side or diameter in pixels (at least 1)."""
        return max(0.5 * self.object_size * image_size, 1.0)


TARGET_STYLE = WorldStyle(
    background=(20, 30, 60), object_color=(230, 80, 50), goal_color=(60, 200, 90), shape="square", object_size=1 / 4
)
SOURCE_STYLE = WorldStyle(
    background=(70, 60, 40), object_color=(240, 220, 60), goal_color=(200, 90, 200), shape="circle", object_size=0.35
)


def _generator(seed: Seed) -> torch.Generator:
    if isinstance(seed, torch.Generator):
        return seed
    gen = torch.Generator()
    if seed is None:
        gen.seed()
    elif isinstance(seed, int) and not isinstance(seed, bool):
        gen.manual_seed(seed)
    else:
        raise TypeError(f"seed must be None, an int or a torch.Generator, got {type(seed).__name__}.")
    return gen


def _check_size(name: str, value: int, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}={value!r}; expected an int >= {minimum}.")


def _check_sizes(batch: int, length: int, image_size: int) -> None:
    _check_size("batch", batch, 1)
    _check_size("length", length, 1)
    _check_size("image_size", image_size, 8)


def smooth_actions(
    batch: int,
    length: int,
    *,
    generator: torch.Generator,
    min_segment: int = 4,
    max_segment: int = 10,
    noise: float = 0.1,
) -> Tensor:
    """Piecewise-constant compass-direction actions with Gaussian noise, ``[batch, length, 2]`` float32.

    Each row is a series of segments of ``min_segment..max_segment`` steps (uniform); a segment holds one of the
    eight unit compass directions, drawn uniformly. ``noise`` is the std of the per-step Gaussian noise; the
    result is clipped to ``[-1, 1]`` and ``action[:, 0]`` is 0 (the DreamerV2 layout). Vectorised: no Python
    loop.
    """
    _check_size("min_segment", min_segment, 1)
    if max_segment < min_segment:
        raise ValueError(f"max_segment={max_segment} must be >= min_segment={min_segment}.")
    num_segments = length // min_segment + 2
    seg_len = torch.randint(min_segment, max_segment + 1, (batch, num_segments), generator=generator)
    ends = seg_len.cumsum(1)
    steps = torch.arange(length).expand(batch, length).contiguous()
    segment = torch.searchsorted(ends, steps, right=True)  # ends[k-1] <= t < ends[k]
    angle = torch.randint(0, 8, (batch, num_segments), generator=generator).float() * (math.pi / 4.0)
    directions = torch.stack([angle.cos(), angle.sin()], -1)
    actions = directions.gather(1, segment[..., None].expand(-1, -1, 2))
    actions = actions + noise * torch.randn(batch, length, 2, generator=generator)
    actions = actions.clamp(-1.0, 1.0)
    actions[:, 0] = 0.0
    return actions


def random_actions(batch: int, length: int, *, generator: torch.Generator) -> Tensor:
    """I.i.d. uniform actions in ``[-1, 1]^2``, ``[batch, length, 2]`` float32, with ``action[:, 0] = 0``."""
    actions = torch.rand(batch, length, 2, generator=generator) * 2.0 - 1.0
    actions[:, 0] = 0.0
    return actions


def rollout(actions: Tensor, start: Tensor, *, image_size: int, style: WorldStyle = TARGET_STYLE) -> Tensor:
    """Object centres ``[B, T, 2]`` (pixel units, ``(x, y)``) under ``actions`` ``[B, T, 2]`` from ``start`` ``[B, 2]``.

    ``p_0 = start`` (``actions[:, 0]`` is not applied), ``p_t = clip(p_{t-1} + speed * image_size * a_t)`` to
    ``[h, image_size - h]`` with ``h`` the object's half extent.
    """
    if actions.dim() != 3 or actions.shape[-1] != 2 or start.shape != (actions.shape[0], 2):
        raise ValueError(
            f"rollout: expected actions [B, T, 2] and start [B, 2], got {tuple(actions.shape)} and "
            f"{tuple(start.shape)}."
        )
    half = style.half_extent(image_size)
    step = actions.float() * (style.speed * image_size)
    positions = [start.float()]
    for t in range(1, actions.shape[1]):
        positions.append((positions[-1] + step[:, t]).clamp(half, image_size - half))
    return torch.stack(positions, 1)


def _coverage(center: Tensor, half: float, edges: Tensor) -> Tensor:
    """Fraction of each pixel ``[e, e + 1)`` covered by ``[center - half, center + half]``.

    ``center`` ``[N]``, pixel left edges ``edges`` ``[N, P]`` -> ``[N, P]``.
    """
    lo = torch.maximum(center[:, None] - half, edges)
    hi = torch.minimum(center[:, None] + half, edges + 1.0)
    return (hi - lo).clamp(0.0, 1.0)


def _shape_mask(positions: Tensor, half: float, shape: str, xs: Tensor, ys: Tensor) -> Tensor:
    """Anti-aliased coverage ``[N, Py, Px]`` of a shape centred at ``positions`` ``[N, 2]`` (``(x, y)``).

    ``xs`` ``[N, Px]`` and ``ys`` ``[N, Py]`` are the left/top edges of the pixel columns and rows drawn.
    """
    x, y = positions[:, 0], positions[:, 1]
    if shape == "square":
        return _coverage(y, half, ys)[:, :, None] * _coverage(x, half, xs)[:, None, :]
    if shape == "circle":
        dy2 = (ys + 0.5 - y[:, None]).pow(2)
        dx2 = (xs + 0.5 - x[:, None]).pow(2)
        dist = (dy2[:, :, None] + dx2[:, None, :]).sqrt()
        return (half + 0.5 - dist).clamp(0.0, 1.0)
    raise ValueError(f"WorldStyle.shape={shape!r}; expected 'square' or 'circle'.")


def _color(rgb: tuple[int, int, int]) -> Tensor:
    return torch.tensor(rgb, dtype=torch.float32)


def render_frames(positions: Tensor, goal: Tensor, *, image_size: int, style: WorldStyle = TARGET_STYLE) -> Tensor:
    """Draw the frames ``[B, T, 3, S, S]`` uint8 of object centres ``[B, T, 2]`` and goal centres ``[B, 2]``.

    The background and the goal marker are drawn once per row and copied to every frame; the object is then
    composited over them (anti-aliased) inside a small patch around each frame's object only, so the cost is
    one copy of the frames plus ``O(B * T * patch^2)``.
    """
    batch, steps = positions.shape[:2]
    size = image_size
    grid = torch.arange(size, dtype=torch.float32).expand(batch, size)
    goal_half = max(0.5 * style.goal_size * size, 1.0)
    goal_mask = _shape_mask(goal.float(), goal_half, "square", grid, grid)[:, None]  # [B, 1, S, S]
    background = _color(style.background)[:, None, None]
    base = background + (_color(style.goal_color)[:, None, None] - background) * goal_mask  # [B, 3, S, S]
    base = base.round_().to(torch.uint8)
    num = batch * steps
    frames = base[:, None].expand(batch, steps, 3, size, size).contiguous().view(num, 3, size * size)

    half = style.half_extent(size)
    extent = half + 0.5  # anti-aliased edges reach half a pixel beyond the shape
    patch = min(math.ceil(2.0 * extent) + 1, size)
    centres = positions.reshape(num, 2).float()
    origin = (centres - extent).floor().clamp(0, size - patch)  # [N, 2] top-left (x, y) of each patch
    offsets = torch.arange(patch, dtype=torch.float32)
    xs, ys = origin[:, :1] + offsets, origin[:, 1:] + offsets  # [N, P] each
    mask = _shape_mask(centres, half, style.shape, xs, ys).reshape(num, 1, patch * patch)
    index = (ys.long()[:, :, None] * size + xs.long()[:, None, :]).reshape(num, 1, patch * patch)
    index = index.expand(num, 3, patch * patch)
    under = frames.gather(2, index).float()
    color = _color(style.object_color)[:, None]
    over = (under + (color - under) * mask).round_().to(torch.uint8)
    frames.scatter_(2, index, over)
    return frames.view(batch, steps, 3, size, size)


def _actions(policy: Policy, batch: int, length: int, generator: torch.Generator) -> Tensor:
    if isinstance(policy, Tensor):
        if policy.shape != (batch, length, 2):
            raise ValueError(f"policy actions must have shape {(batch, length, 2)}, got {tuple(policy.shape)}.")
        actions = policy.detach().to("cpu", torch.float32).clamp(-1.0, 1.0)
        actions[:, 0] = 0.0
        return actions
    if policy == "smooth":
        return smooth_actions(batch, length, generator=generator)
    if policy == "random":
        return random_actions(batch, length, generator=generator)
    raise ValueError(f"policy={policy!r}; expected 'smooth', 'random' or a [batch, length, 2] action tensor.")


def _episodes(
    batch: int, length: int, image_size: int, style: WorldStyle, generator: torch.Generator, policy: Policy
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(pixels [B, T, 3, S, S] uint8, actions [B, T, 2], reward [B, T], positions [B, T, 2])`` of fresh
    episodes."""
    half = style.half_extent(image_size)
    span = image_size - 2.0 * half
    start = half + span * torch.rand(batch, 2, generator=generator)
    goal = half + span * torch.rand(batch, 2, generator=generator)
    actions = _actions(policy, batch, length, generator)
    positions = rollout(actions, start, image_size=image_size, style=style)
    reward = -(positions - goal[:, None]).norm(dim=-1) / image_size
    reward[:, 0] = 0.0
    return render_frames(positions, goal, image_size=image_size, style=style), actions, reward, positions


def _is_init(batch: int, length: int) -> Tensor:
    is_init = torch.zeros(batch, length, dtype=torch.bool)
    is_init[:, 0] = True
    return is_init


def target_batch(
    batch: int,
    length: int,
    *,
    image_size: int = 64,
    seed: Seed = None,
    policy: Policy = "smooth",
    device: torch.device | str | None = None,
    return_positions: bool = False,
) -> TensorDict:
    """Target-domain episodes with actions and rewards.

    Args:
        batch, length: number of episodes ``B`` and frames per episode ``T`` (``>= 1``).
        image_size: frame side ``S`` (``>= 8``).
        seed: an int, a ``torch.Generator`` (drawn from, so successive calls give fresh batches) or None
            (non-deterministic).
        policy: ``"smooth"`` (:func:`smooth_actions`), ``"random"`` (:func:`random_actions`) or a ``[B, T, 2]``
            action tensor (clipped to ``[-1, 1]``; its row 0 is replaced by 0).
        device: where the result is put (generated on CPU).
        return_positions: also return the object's centre of every frame under ``"position"`` (the same
            draws: a seed gives the same frames with or without it).

    Returns:
        TensorDict ``[B, T]`` with ``pixels`` uint8 ``[B, T, 3, S, S]``, ``action`` float32 ``[B, T, 2]``
        (``action[:, t]`` produced frame ``t``; ``action[:, 0] = 0``), ``reward`` float32 ``[B, T]`` (reward
        on arriving at frame ``t``; ``reward[:, 0] = 0``) and ``is_init`` bool ``[B, T]`` (true at ``t = 0``);
        with ``return_positions``, ``position`` float32 ``[B, T, 2]`` (pixel units, ``(x, y)``, as
        :func:`rollout`).
    """
    _check_sizes(batch, length, image_size)
    pixels, actions, reward, positions = _episodes(batch, length, image_size, TARGET_STYLE, _generator(seed), policy)
    td = TensorDict(
        {keys.PIXELS: pixels, keys.ACTION: actions, keys.REWARD: reward, keys.IS_INIT: _is_init(batch, length)},
        batch_size=[batch, length],
    )
    if return_positions:
        td[POSITION] = positions
    return td.to(device) if device is not None else td


def source_batch(
    batch: int,
    length: int,
    *,
    image_size: int = 64,
    seed: Seed = None,
    policy: Literal["smooth", "random"] = "smooth",
    device: torch.device | str | None = None,
    return_positions: bool = False,
) -> TensorDict:
    """Action-free source-domain clips (another look, the same kind of motion).

    Arguments as :func:`target_batch`. Returns a TensorDict ``[B, T]`` with only ``pixels`` uint8
    ``[B, T, 3, S, S]`` and ``is_init`` bool ``[B, T]`` (true at ``t = 0``): no ``action``, no ``reward``;
    with ``return_positions``, also ``position`` (for analysis: the ground truth a learner never sees).
    """
    _check_sizes(batch, length, image_size)
    pixels, _, _, positions = _episodes(batch, length, image_size, SOURCE_STYLE, _generator(seed), policy)
    td = TensorDict({keys.PIXELS: pixels, keys.IS_INIT: _is_init(batch, length)}, batch_size=[batch, length])
    if return_positions:
        td[POSITION] = positions
    return td.to(device) if device is not None else td


def veorl_batch(
    batch: int,
    length: int,
    window: int,
    source_length: int,
    *,
    image_size: int = 64,
    seed: Seed = None,
    policy: Policy = "smooth",
    device: torch.device | str | None = None,
) -> TensorDict:
    """One world-model batch in the nested layout the VeoRL losses read.

    One target episode of ``max(length, window)`` frames is drawn per row; ``("target", ...)`` is its first
    ``length`` steps (all keys) and ``("target_window", "pixels")`` its first ``window`` frames. ``("source",
    ...)`` holds independent source clips.

    Args:
        batch: rows ``B``; length: target sequence length ``T >= 1``; window: target window length ``W >= 2``;
        source_length: source clip length ``Ts >= 2``; image_size, seed, policy, device: as :func:`target_batch`
        (``policy`` drives the target episodes; a tensor must be ``[B, max(T, W), 2]``).

    Returns:
        TensorDict with ``batch_size=[]`` and sub-TensorDicts ``"target"`` ``[B, T]`` (``pixels``, ``action``,
        ``reward``, ``is_init``), ``"target_window"`` ``[B, W]`` (``pixels``) and ``"source"`` ``[B, Ts]``
        (``pixels``, ``is_init``).
    """
    _check_sizes(batch, length, image_size)
    _check_size("window", window, 2)
    _check_size("source_length", source_length, 2)
    gen = _generator(seed)
    episode = target_batch(batch, max(length, window), image_size=image_size, seed=gen, policy=policy)
    source = source_batch(batch, source_length, image_size=image_size, seed=gen)
    td = TensorDict(
        {
            keys.TARGET: episode[:, :length],
            keys.TARGET_WINDOW: TensorDict({keys.PIXELS: episode[keys.PIXELS][:, :window]}, batch_size=[batch, window]),
            keys.SOURCE: source,
        },
        batch_size=[],
    )
    return td.to(device) if device is not None else td
