"""The divergence guard: stop a run whose losses or gradients blow up, before the blown-up update is stepped.

A diverging run (a learning rate far too high, bad data) otherwise runs to "finished" with a value loss of
1e14 and a report that looks normal. :class:`DivergenceGuard` is asked about every loss step of every update,
after the backward pass and before ``optimizer.step()``:

* a non-finite loss, loss term or gradient norm always stops the run;
* a loss term whose magnitude exceeds ``max_loss`` stops it (the biggest averaged term seen in this project's
  runs is about 1e4: the summed image log-likelihood at 64 px);
* a gradient norm (before clipping) above ``max_grad_norm`` stops it;
* a gradient norm more than ``growth`` times the median of the step's last ``window`` norms (once ``window``
  are seen) stops it: growth by orders of magnitude.

Stopping raises :class:`TrainingDiverged`, naming the loss step, the term, its value, the bound and the update,
with nothing stepped: the parameters and every checkpoint written so far stay those of the last good update.
The guard's windows are part of the trainer's checkpoint, so a resumed run decides exactly as a straight one.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass, field
from typing import Any

__all__ = ["DivergenceGuard", "TrainingDiverged"]


class TrainingDiverged(FloatingPointError):
    """A loss step's loss or gradient norm crossed the guard's bounds; nothing was stepped.

    Attributes: ``step`` (the loss step), ``term`` (``"loss_value"``, ``"grad_norm"``, ...), ``value``,
    ``bound`` (None for a non-finite value), ``update`` (the 1-based update that was refused).
    """

    def __init__(self, message: str, *, step: str, term: str, value: float, bound: float | None, update: int):
        super().__init__(message)
        self.step, self.term, self.value, self.bound, self.update = step, term, value, bound, update

    def record(self) -> dict[str, Any]:
        """A JSON-able summary (what ``diverged.json`` holds)."""
        return {"step": self.step, "term": self.term, "value": self.value, "bound": self.bound, "update": self.update}


@dataclass
class DivergenceGuard:
    """Bounds on each loss step's terms and gradient norm (None switches a bound off; non-finite always stops).

    Args:
        max_loss: the largest magnitude a loss term (and a step's total) may have.
        max_grad_norm: the largest gradient norm (before clipping).
        growth: the largest ratio of a gradient norm to the median of the step's last ``window`` norms.
        window: updates in that median (the growth check starts once it is full).
        fix: the advice appended to the message (the command line names its config keys here).
    """

    max_loss: float | None = 1e6
    max_grad_norm: float | None = 1e6
    growth: float | None = 1e3
    window: int = 200
    fix: str = "Lower the learning rate (or raise the guard's bound if the values are legitimate) and resume."
    _norms: dict[str, deque] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("max_loss", "max_grad_norm", "growth"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"DivergenceGuard: {name}={value!r}; expected a positive number or None (off).")
        if self.window < 1:
            raise ValueError(f"DivergenceGuard: window={self.window!r}; expected >= 1.")

    def check(self, step: str, update: int, terms: dict[str, float], grad_norm: float | None) -> None:
        """Raise :class:`TrainingDiverged` if ``terms`` (``{"loss_x": value}``, with the step's total under
        ``"loss"``) or ``grad_norm`` of loss step ``step`` at (1-based) ``update`` cross a bound; else remember
        the norm. ``grad_norm=None``: no norm to judge (an fp16 step whose scaled gradients overflowed, which the
        scaler skips); the terms are still checked."""
        for term, value in terms.items():
            if not math.isfinite(value):
                self._stop(step, update, term, value, None, "is not finite")
            if self.max_loss is not None and abs(value) > self.max_loss:
                self._stop(step, update, term, value, self.max_loss, f"exceeds max_loss={self.max_loss:g}")
        if grad_norm is None:
            return
        if not math.isfinite(grad_norm):
            self._stop(step, update, "grad_norm", grad_norm, None, "is not finite")
        if self.max_grad_norm is not None and grad_norm > self.max_grad_norm:
            self._stop(step, update, "grad_norm", grad_norm, self.max_grad_norm, f"exceeds {self.max_grad_norm:g}")
        norms = self._norms.setdefault(step, deque(maxlen=self.window))
        if self.growth is not None and len(norms) == self.window:
            median = statistics.median(norms)
            if median > 0 and grad_norm > self.growth * median:
                self._stop(
                    step,
                    update,
                    "grad_norm",
                    grad_norm,
                    self.growth * median,
                    f"is {grad_norm / median:.3g}x the median {median:.3g} of the last {self.window} updates "
                    f"(growth={self.growth:g})",
                )
        norms.append(grad_norm)

    def _stop(self, step: str, update: int, term: str, value: float, bound: float | None, why: str) -> None:
        raise TrainingDiverged(
            f"training diverged at update {update}: loss step {step!r}, {term} = {value:.4g} {why}; nothing was "
            f"stepped, and no checkpoint of this update was written. {self.fix}",
            step=step,
            term=term,
            value=value,
            bound=bound,
            update=update,
        )

    def state_dict(self) -> dict[str, list[float]]:
        return {step: list(norms) for step, norms in self._norms.items()}

    def load_state_dict(self, state: dict[str, list[float]]) -> None:
        self._norms = {step: deque(norms, maxlen=self.window) for step, norms in state.items()}
