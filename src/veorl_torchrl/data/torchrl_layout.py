"""The one adapter from TorchRL's ``("next", ...)`` transition layout to VeoRL's DreamerV2 row layout.

What a :class:`torchrl.collectors.Collector` writes, and what a ``SliceSampler`` returns, is a slice of ``T``
*transitions*: step ``t`` holds the frame ``o_t`` at the root, the action ``a_t`` taken there, and under
``"next"`` the frame ``o_{t+1}`` it led to, the reward ``r_{t+1}`` received on arrival and the
``done`` / ``terminated`` / ``truncated`` flags of that arrival (``is_init`` at the root when the env has an
``InitTracker``). Those ``T`` steps carry ``T + 1`` distinct frames: ``o_0 .. o_{T-1}`` at the root and
``o_T`` only under ``("next", ...)`` of the last step.

VeoRL's losses read the DreamerV2 row layout of :mod:`veorl_torchrl.data.keys` (what the dataset caches hold):
row ``t`` is the frame ``o_t``, the action that led to it, the reward on arriving at it, ``discount`` (0 where
``o_t`` is terminal) and ``is_init`` (true where the recurrent state is reset). :func:`from_torchrl_layout`
turns a ``[*B, T]`` transition slice into ``[*B, T + 1]`` rows, one per frame, none dropped:

===========  ===========================================  ==================================================
row          frame (``pixels``)                           ``action``, ``reward``, ``discount``, ``is_init``
===========  ===========================================  ==================================================
``0``        ``o_0``: root ``pixels[0]``                  0, 0, 1, True
``t + 1``    ``o_{t+1}``: ``("next", "pixels")[t]``       ``action[t]``, ``("next", "reward")[t]``,
                                                          ``1 - ("next", "terminated")[t]``, False
===========  ===========================================  ==================================================

Row 0 follows the stored episodes' convention for an episode's first row (``action[0] = 0``, ``reward[0] =
0``). When the slice starts inside an episode, the action and reward that led to ``o_0`` belong to the step
before the slice, which the slice does not hold: row 0 then carries the same zeros, and ``is_init`` resets the
state there as the stored-data buffers do at every slice start. So a slice that starts inside an episode differs
from the same slice of the stored rows in row 0 only: its action is 0 instead of ``a_{-1}`` (the first recurrent
step after the reset sees a zero action) and its reward target is 0 instead of ``r_0`` (one target in ``T + 1``).

**Episode boundaries inside a slice.** A new episode starts at root step ``t >= 1`` when ``("next",
"done")[t - 1]`` is true (or, without ``done``, ``terminated | truncated``), when ``is_init[t]`` is true, or when
``("collector", "traj_ids")`` changes between ``t - 1`` and ``t``. Then ``("next", "pixels")[t - 1]`` is the
old episode's last frame and the root ``pixels[t]`` is the new episode's ``o_0``, a frame no other entry holds:
such a slice carries ``T + 1 + k`` frames for ``k`` boundaries, more than ``T + 1`` rows can hold. Slices of a
``SliceSampler`` with ``traj_key=("collector", "traj_ids")`` (or ``end_key=("next", "done")``) never contain
one, since they stay inside one trajectory (a slice may *end* at an episode's last frame: that is not a
boundary). ``boundaries="raise"`` (the default) refuses a slice with a boundary, naming the slice and the step;
``boundaries="restart"`` lays out the rows of the episodes in order, the new episode's ``o_0`` as an
episode-start row (zero action and reward, ``is_init`` true), and keeps the first ``T + 1`` of them, which cuts
the slice's last ``k`` frames (a collector's raw batch, which runs across episodes, needs this). Such rows hold two
episodes: the trunk loss and ``start_states`` reset the state at the inner ``is_init``, while the BAN and plan-net
losses refuse them (their windows must lie inside one episode), as they refuse stored rows that cross an episode.

Only the row entries are written (``pixels``, ``action``, ``reward``, ``discount`` when the data says which
arrivals terminated, ``is_init``, the trajectory ids under their own key when present, and ``extra_keys``);
bookkeeping such as ``index`` and ``("collector", "slice_end")`` is left out. The input is never modified.
:func:`to_torchrl_layout` is the inverse for rows without a mid-sequence episode start, and
:class:`FromTorchRLLayout` is the adapter as a TorchRL ``Transform`` for ``ReplayBuffer(transform=...)``.

Examples:
    >>> rb = TensorDictReplayBuffer(
    ...     storage=LazyTensorStorage(10_000),
    ...     sampler=SliceSampler(slice_len=50, traj_key=("collector", "traj_ids"), output_layout="batch_time"),
    ...     batch_size=16 * 50,
    ... )
    >>> for batch in collector:
    ...     rb.extend(batch)
    >>> rows = from_torchrl_layout(rb.sample())          # [16, 51]: pixels, action, reward, discount, is_init
    >>> batch = TensorDict({"target": rows}, batch_size=[])
    >>> trunk_loss(batch)                                   # every VeoRL loss reads these rows
    >>> start_states(world_model, batch, in_keys=trunk_loss.tensor_keys)  # [16 * 51] imagination starts
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

from veorl_torchrl.data import keys

__all__ = ["BOUNDARY_MODES", "FromTorchRLLayout", "from_torchrl_layout", "to_torchrl_layout"]

BOUNDARY_MODES = ("raise", "restart")
"""What :func:`from_torchrl_layout` does with an episode boundary inside a slice: refuse it, or restart the rows."""

_MASK_KEY = ("collector", "mask")
_NEXT = "next"


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _next(key: NestedKey) -> tuple[str, ...]:
    return (_NEXT, *_as_tuple(key))


def _present(td: TensorDictBase) -> list[str]:
    return sorted(map(str, td.keys(include_nested=True, leaves_only=True)))


def _require(td: TensorDictBase, key: NestedKey, argument: str, what: str) -> torch.Tensor:
    value = td.get(key, None)
    if value is None:
        raise KeyError(
            f"from_torchrl_layout: the input TensorDict has no {key!r} ({what}). Collect with an env that writes "
            f"it, or name the entry that holds it with {argument}=... . Keys present: {_present(td)}."
        )
    return value


def _episode_starts(
    td: TensorDictBase,
    *,
    done_key: NestedKey,
    terminated_key: NestedKey,
    truncated_key: NestedKey,
    is_init_key: NestedKey | None,
    traj_key: NestedKey | None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``[B, T]`` bool, true where root step ``t`` holds an episode's first frame (always at ``t = 0``), and the
    ``[B, T - 1]`` signals that said so for ``t >= 1``, by name (for the error messages)."""
    batch, steps = td.batch_size
    signals: dict[str, torch.Tensor] = {}
    done = td.get(_next(done_key), None)
    if done is None:
        flags = [td.get(_next(k), None) for k in (terminated_key, truncated_key)]
        flags = [f for f in flags if f is not None]
        done = (flags[0] | flags[1]) if len(flags) == 2 else (flags[0] if flags else None)
    if done is not None:
        signals[f"{_next(done_key)!r} of the step before"] = done.reshape(batch, steps, -1).any(-1)[:, :-1].bool()
    if is_init_key is not None and (is_init := td.get(is_init_key, None)) is not None:
        signals[f"{is_init_key!r}"] = is_init.reshape(batch, steps, -1).any(-1)[:, 1:].bool()
    if traj_key is not None and (traj := td.get(traj_key, None)) is not None:
        traj = traj.reshape(batch, steps, -1)
        signals[f"a new {traj_key!r}"] = (traj[:, 1:] != traj[:, :-1]).any(-1)
    starts = torch.ones(batch, steps, dtype=torch.bool, device=td.device)
    starts[:, 1:] = torch.zeros(batch, steps - 1, dtype=torch.bool, device=td.device)
    for signal in signals.values():
        starts[:, 1:] |= signal
    return starts, signals


def _discount(
    td: TensorDictBase, *, done_key: NestedKey, terminated_key: NestedKey, truncated_key: NestedKey
) -> torch.Tensor | None:
    """``[B, T]`` float32 ``1 - terminated`` of each arrival, or None when the data cannot tell termination."""
    batch, steps = td.batch_size
    terminated = td.get(_next(terminated_key), None)
    if terminated is None:
        done, truncated = td.get(_next(done_key), None), td.get(_next(truncated_key), None)
        if done is None or truncated is None:
            return None
        terminated = done.to(torch.bool) & ~truncated.to(torch.bool)
    return 1.0 - terminated.reshape(batch, steps, -1).any(-1).to(torch.float32)


def _row_sources(
    td: TensorDictBase,
    *,
    pixels_key: NestedKey,
    action_key: NestedKey,
    reward_key: NestedKey,
    done_key: NestedKey,
    terminated_key: NestedKey,
    truncated_key: NestedKey,
    traj_key: NestedKey | None,
    extra_keys: Sequence[NestedKey],
) -> tuple[TensorDict, TensorDict]:
    """Two ``[B, T]`` TensorDicts of row entries: ``start[t]`` the row of root frame ``t`` as an episode start,
    ``arrival[t]`` the row of ``("next", ...)`` frame ``t``."""
    batch, steps = td.batch_size
    pixels = _require(td, pixels_key, "pixels_key", "the frames o_0 .. o_{T-1}")
    next_pixels = _require(td, _next(pixels_key), "pixels_key", "the frames o_1 .. o_T")
    if pixels.shape != next_pixels.shape:
        raise ValueError(
            f"from_torchrl_layout: {pixels_key!r} has shape {tuple(pixels.shape)} but {_next(pixels_key)!r} has "
            f"{tuple(next_pixels.shape)}; both hold frames of the same env and need the same shape."
        )
    action = _require(td, action_key, "action_key", "the action a_t taken at each step")
    if action.dim() == td.batch_dims:
        raise ValueError(
            f"from_torchrl_layout: {action_key!r} has shape {tuple(action.shape)}, one index per step; the row "
            "layout stores actions as vectors (discrete ones one-hot, as the datasets do). Collect with a one-hot "
            "action spec (GymWrapper(categorical_action_encoding=False)) or one-hot encode the actions first."
        )
    action = action.to(torch.float32)
    reward = _require(td, _next(reward_key), "reward_key", "the reward r_{t+1} on arriving at o_{t+1}")
    if reward.numel() != batch * steps:
        raise ValueError(
            f"from_torchrl_layout: {_next(reward_key)!r} has shape {tuple(reward.shape)}; expected one scalar "
            f"per step, [{batch}, {steps}] or [{batch}, {steps}, 1]."
        )
    reward = reward.reshape(batch, steps)
    false = torch.zeros(batch, steps, dtype=torch.bool, device=td.device)
    start = {
        keys.PIXELS: pixels,
        keys.ACTION: torch.zeros_like(action),
        keys.REWARD: torch.zeros_like(reward),
        keys.IS_INIT: ~false,
    }
    arrival = {keys.PIXELS: next_pixels, keys.ACTION: action, keys.REWARD: reward, keys.IS_INIT: false}
    discount = _discount(td, done_key=done_key, terminated_key=terminated_key, truncated_key=truncated_key)
    if discount is not None:
        start[keys.DISCOUNT], arrival[keys.DISCOUNT] = torch.ones_like(discount), discount
    if traj_key is not None and (traj := td.get(traj_key, None)) is not None:
        start[_as_tuple(traj_key)] = arrival[_as_tuple(traj_key)] = traj
    for key in extra_keys:
        start[_as_tuple(key)] = _require(td, key, "extra_keys", "an extra per-frame entry")
        arrival[_as_tuple(key)] = _require(td, _next(key), "extra_keys", "an extra per-frame entry")
    as_td = lambda d: TensorDict(d, batch_size=[batch, steps], device=td.device)  # noqa: E731
    return as_td(start), as_td(arrival)


def _check_continuity(start: TensorDict, arrival: TensorDict, starts: torch.Tensor, pixels_key: NestedKey) -> None:
    """Raise where a root frame differs from the previous step's next frame inside an episode."""
    root, following = start[keys.PIXELS][:, 1:], arrival[keys.PIXELS][:, :-1]
    broken = (root != following).reshape(*starts.shape[:1], starts.shape[1] - 1, -1).any(-1) & ~starts[:, 1:]
    if broken.any():
        b, t = (int(i) for i in broken.nonzero()[0])
        raise ValueError(
            f"from_torchrl_layout: slice {b}, step {t + 1}: the root {pixels_key!r} is not the frame "
            f"{_next(pixels_key)!r} of step {t}, though no episode boundary is flagged there (no done, no "
            "is_init, the same trajectory id): the steps are not consecutive transitions of one env. Pass slices "
            "[batch, time] (SliceSampler(output_layout='batch_time'), or reshape a flat sample to "
            "[num_slices, slice_len]), or check_continuity=False to skip this check."
        )


def from_torchrl_layout(
    td: TensorDictBase,
    *,
    pixels_key: NestedKey = "pixels",
    action_key: NestedKey = "action",
    reward_key: NestedKey = "reward",
    done_key: NestedKey = "done",
    terminated_key: NestedKey = "terminated",
    truncated_key: NestedKey = "truncated",
    is_init_key: NestedKey | None = "is_init",
    traj_key: NestedKey | None = ("collector", "traj_ids"),
    extra_keys: Sequence[NestedKey] = (),
    boundaries: Literal["raise", "restart"] = "raise",
    check_continuity: bool = True,
) -> TensorDict:
    """Turn ``[*B, T]`` transition slices (TorchRL's ``("next", ...)`` layout) into ``[*B, T + 1]`` VeoRL rows.

    See the module docstring for the row table and the boundary rules.

    Args:
        td: transitions with the time dimension last among the batch dimensions (a ``SliceSampler`` sample in
            ``output_layout="batch_time"``, or a single ``[T]`` collector batch). Left unchanged.
        pixels_key: the frame entry, read at the root (``o_t``) and under ``"next"`` (``o_{t+1}``).
        action_key: the action at the root (float or one-hot vectors; cast to float32).
        reward_key, done_key, terminated_key, truncated_key: entries under ``"next"``. ``reward`` is required;
            the flags are optional (``discount`` is written when ``terminated``, or ``done`` and ``truncated``,
            are present; boundaries are found from ``done``, or ``terminated | truncated``).
        is_init_key: the root ``InitTracker`` entry (optional; None ignores it).
        traj_key: the trajectory ids (optional; None ignores them). Copied to the rows under the same key.
        extra_keys: more per-frame entries converted like ``pixels`` (row 0 from the root, row ``t + 1`` from
            ``("next", key)``), e.g. ``"success"``; written under the same keys.
        boundaries: ``"raise"`` (refuse a slice that spans two episodes) or ``"restart"`` (restart the rows at
            the new episode's first frame and cut the slice's last frames, one per boundary).
        check_continuity: raise where the root frame of step ``t`` is not ``("next", pixels)`` of step
            ``t - 1`` inside an episode (steps that are not consecutive: a flat sample of several slices).

    Returns:
        TensorDict ``[*B, T + 1]`` with ``pixels``, ``action`` float32 ``[*B, T + 1, A]``, ``reward``
        ``[*B, T + 1]``, ``is_init`` bool ``[*B, T + 1]``, ``discount`` float32 ``[*B, T + 1]`` (when the
        termination flags are there), the trajectory ids and ``extra_keys``.

    Raises:
        KeyError: a required entry is missing (names it and lists the entries present).
        ValueError: a mid-slice episode boundary with ``boundaries="raise"``, padded steps (a
            ``("collector", "mask")`` with false entries), broken continuity, index actions or bad shapes.
    """
    if boundaries not in BOUNDARY_MODES:
        raise ValueError(f"from_torchrl_layout: boundaries={boundaries!r}; expected one of {list(BOUNDARY_MODES)}.")
    if td.batch_dims < 1 or td.batch_size[-1] < 1:
        raise ValueError(
            f"from_torchrl_layout: the input has batch size {list(td.batch_size)}; expected [..., T] with T >= 1 "
            "steps along the last batch dimension."
        )
    mask = td.get(_MASK_KEY, None)
    if mask is not None and not bool(mask.all()):
        raise ValueError(
            f"from_torchrl_layout: {_MASK_KEY!r} marks {int((~mask.bool()).sum())} padded steps; padding is not a "
            "transition. Sample with SliceSampler(strict_length=True) (no padding), or drop the padded slices."
        )
    lead, steps = td.batch_size[:-1], td.batch_size[-1]
    flat = td.reshape(-1, steps)
    starts, signals = _episode_starts(
        flat,
        done_key=done_key,
        terminated_key=terminated_key,
        truncated_key=truncated_key,
        is_init_key=is_init_key,
        traj_key=traj_key,
    )
    start, arrival = _row_sources(
        flat,
        pixels_key=pixels_key,
        action_key=action_key,
        reward_key=reward_key,
        done_key=done_key,
        terminated_key=terminated_key,
        truncated_key=truncated_key,
        traj_key=traj_key,
        extra_keys=extra_keys,
    )
    if check_continuity:
        _check_continuity(start, arrival, starts, pixels_key)
    inner = starts[:, 1:]
    if not inner.any():
        rows = torch.cat([start[:, :1], arrival], dim=1)
    elif boundaries == "raise":
        b, t = (int(i) for i in inner.nonzero()[0])
        said = " and ".join(name for name, signal in signals.items() if signal[b, t])
        raise ValueError(
            f"from_torchrl_layout: slice {b} spans two episodes: a new one starts at root step {t + 1} ({said} "
            f"says so), so its {steps} steps hold more frames than {steps + 1} rows can keep. Sample slices "
            "inside one trajectory "
            "(SliceSampler(traj_key=('collector', 'traj_ids')) or end_key=('next', 'done')), or pass "
            "boundaries='restart' to restart the rows at the new episode and cut the slice's last frames."
        )
    else:
        rows = _restart_rows(start, arrival, starts)
    return rows.reshape(*lead, steps + 1)


def _restart_rows(start: TensorDict, arrival: TensorDict, starts: torch.Tensor) -> TensorDict:
    """The first ``T + 1`` of the rows ``start[t]`` (where ``starts[:, t]``) then ``arrival[t]``, for ``t`` in order."""
    batch, steps = starts.shape
    step = torch.arange(steps, device=starts.device).expand(batch, steps)
    arrival_pos = torch.cumsum(1 + starts.long(), dim=1) - 1  # each step adds its arrival row, after its start row
    source = torch.full((batch, 2 * steps), -1, dtype=torch.long, device=starts.device)
    slices = torch.arange(batch, device=starts.device)[:, None].expand(batch, steps)
    source[slices, arrival_pos] = steps + step  # arrival rows are the second half of cat([start, arrival])
    source[slices[starts], arrival_pos[starts] - 1] = step[starts]
    both = torch.cat([start, arrival], dim=1)
    return both[slices[:, :1].expand(batch, steps + 1), source[:, : steps + 1]]


def to_torchrl_layout(
    rows: TensorDictBase,
    *,
    pixels_key: NestedKey = "pixels",
    action_key: NestedKey = "action",
    reward_key: NestedKey = "reward",
    is_init_key: NestedKey = "is_init",
    extra_keys: Sequence[NestedKey] = (),
) -> TensorDict:
    """The inverse of :func:`from_torchrl_layout`: ``[*B, N]`` rows (one episode each) to ``[*B, N - 1]`` steps.

    Step ``t`` gets root ``pixels`` = row ``t``'s frame, ``action`` = row ``t + 1``'s, ``is_init`` = row ``t``'s
    (``[..., 1]``), and under ``"next"`` row ``t + 1``'s frame, ``reward`` (``[..., 1]``), ``terminated`` =
    ``discount == 0`` (False without ``discount``), ``done`` = ``terminated`` and ``truncated`` = False. Row 0's
    action and reward have no step to go to and are dropped; the rows do not record truncation, so it comes back
    False. Rows with an episode start after row 0 raise (a transition across episodes does not exist).
    """
    if rows.batch_dims < 1 or rows.batch_size[-1] < 2:
        raise ValueError(
            f"to_torchrl_layout: the rows have batch size {list(rows.batch_size)}; expected [..., N] with N >= 2 "
            "frames along the last batch dimension."
        )
    for key in (keys.PIXELS, keys.ACTION, keys.REWARD):
        if rows.get(key, None) is None:
            raise KeyError(
                f"to_torchrl_layout: the rows have no {key!r}; they need {keys.PIXELS!r}, {keys.ACTION!r} and "
                f"{keys.REWARD!r} (the row layout of veorl_torchrl.data.keys). Keys present: {_present(rows)}."
            )
    is_init = rows.get(keys.IS_INIT, None)
    if is_init is not None and bool(is_init[..., 1:].any()):
        raise ValueError(
            f"to_torchrl_layout: {keys.IS_INIT!r} marks an episode start after row 0; the rows must hold one "
            "episode each (split them at the episode starts first)."
        )
    before, after = rows[..., :-1], rows[..., 1:]  # rows t and t + 1 of step t
    size = before.batch_size
    flag = lambda x: x.reshape(*size, 1)  # noqa: E731
    discount = after.get(keys.DISCOUNT, None)
    terminated = discount == 0 if discount is not None else torch.zeros(size, dtype=torch.bool, device=rows.device)
    out = TensorDict(
        {
            pixels_key: before[keys.PIXELS],
            action_key: after[keys.ACTION],
            is_init_key: flag(torch.arange(size[-1], device=rows.device).expand(size) == 0),
            _NEXT: {
                pixels_key: after[keys.PIXELS],
                reward_key: flag(after[keys.REWARD]),
                "terminated": flag(terminated),
                "done": flag(terminated),
                "truncated": flag(torch.zeros_like(terminated)),
            },
        },
        batch_size=size,
        device=rows.device,
    )
    for key in extra_keys:
        out[_as_tuple(key)] = before[key]
        out[_next(key)] = after[key]
    return out


class FromTorchRLLayout(Transform):
    """:func:`from_torchrl_layout` as a TorchRL ``Transform``, for replay buffers that return VeoRL rows.

    ``ReplayBuffer(storage=..., sampler=SliceSampler(..., output_layout="batch_time"),
    transform=FromTorchRLLayout())`` (or ``rb.append_transform(FromTorchRLLayout())``) stores transitions as the
    collector writes them and returns ``[B, T + 1]`` rows from ``sample()``. Use the plain ``ReplayBuffer``:
    ``TensorDictReplayBuffer.sample`` writes the sampler's ``[B, T]`` ``index`` into the result after the
    transforms ran, which fails on ``T + 1`` rows. Not an env transform (it changes the batch shape).

    Keyword arguments are those of :func:`from_torchrl_layout`.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(in_keys=[], out_keys=[])
        unknown = set(kwargs) - set(from_torchrl_layout.__kwdefaults__)
        if unknown:
            raise TypeError(
                f"FromTorchRLLayout: unknown argument(s) {sorted(unknown)}; expected keyword arguments of "
                f"from_torchrl_layout: {sorted(from_torchrl_layout.__kwdefaults__)}."
            )
        self.layout_kwargs = dict(kwargs)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return from_torchrl_layout(tensordict, **self.layout_kwargs)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "FromTorchRLLayout changes the batch shape ([B, T] steps to [B, T + 1] rows): use it on replay-buffer "
            "samples (ReplayBuffer(transform=...)) or call it on a sampled batch, not inside a TransformedEnv."
        )

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)
