"""What the network did in one run and what every receiver used: :class:`NetworkRecord`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from predsync.scenario.channels import EdgeChannel
from predsync.simulation.realization import Realization

Array = np.ndarray

__all__ = ["NetworkRecord"]


@dataclass(eq=False)
class NetworkRecord:
    """What the network did in one run and what every receiver used (for the certificate).

    Attributes
    ----------
    receive, send : str
        Receive policy and send mode.
    realization : Realization
    age : (K+1, E) int32 array or None
        The age each receiver read the message it used at (``-1``: none yet); ``None``:
        the ideal network's (``tau`` from ``k = tau`` on), built on demand by :meth:`ages`.
    fill : (K+1, E) bool array, a function returning it, or None
        Whether the receiver filled entries by ``S`` at that step (``None``: never; a
        function: computed when first asked for).
    channels : tuple of EdgeChannel
    offsets : (N+1,) array
        Clock offsets ``c_0..c_N``.
    """

    receive: str
    send: str
    realization: Realization
    age: Array | None
    fill: Array | Callable[[], Array] | None
    channels: tuple[EdgeChannel, ...]
    offsets: Array

    def _tau(self) -> Array:
        return np.array([ch.delay for ch in self.channels], dtype=np.int64)

    def ages(self) -> Array:
        """``age`` as an array (the ideal network's built on demand)."""
        if self.age is not None:
            return self.age
        tau = self._tau()
        k = np.arange(self.realization.steps + 1)[:, None]
        return np.where(k >= tau, tau, -1).astype(np.int32)

    def fills(self) -> Array:
        """``fill`` as an array."""
        if callable(self.fill):
            self.fill = self.fill()
        if self.fill is not None:
            return self.fill
        return np.zeros((self.realization.steps + 1, len(self.channels)), dtype=bool)

    def fill_steps(self) -> Array:
        """Per edge: steps at which entries were filled by ``S`` (after the first arrival)."""
        if self.fill is None:
            return np.zeros(len(self.channels), dtype=np.int64)
        return self.fills().sum(axis=0)

    def max_age(self) -> Array:
        """Per edge: the largest age of a message used (``-1``: none)."""
        if self.age is None:
            tau = self._tau()
            return np.where(tau <= self.realization.steps, tau, -1)
        return self.age.max(axis=0, initial=-1)

    def outside_bound(self) -> Array:
        """Per edge: steps ``k >= tau_bar`` at which the message used was not between
        ``tau`` and ``tau_bar`` old (or there was none): where the claim of
        docs/networks.md#exactness-under-bounded-jitter does not apply."""
        if self.age is None:
            return np.zeros(len(self.channels), dtype=np.int64)
        tau = self._tau()
        tb = np.array([ch.bound for ch in self.channels])
        k = np.arange(self.age.shape[0])[:, None]
        late = (k >= tb) & ((self.age < tau) | (self.age > tb))
        return late.sum(axis=0)

    def ideal(self) -> bool:
        """The paper's network: every message ``tau`` late, ``tau_bar = tau``, no offsets."""
        return (
            self.realization.ideal
            and not self.offsets.any()
            and all(ch.bound == ch.delay for ch in self.channels)
        )

    def within_bound(self) -> bool:
        """Whether the claim's hypothesis held on every edge: stamps read correctly (no
        clock offsets), ``freshest`` or ``playout`` (or the ideal network, where ``nominal``
        is the same), and every age in ``tau..tau_bar`` from ``k = tau_bar`` on."""
        if self.ideal():
            return True
        return (
            self.receive in ("freshest", "playout")
            and not self.offsets.any()
            and not self.outside_bound().any()
        )

    def why_not(self) -> list[str]:
        """Why the claim does not apply (empty when :meth:`within_bound`)."""
        if self.within_bound():
            return []
        out = []
        if self.receive == "nominal":
            out.append("receive nominal reads every message as tau old")
        if self.offsets.any():
            out.append("clock offsets bias the ages")
        outside = self.outside_bound()
        if outside.any():
            ages = self.max_age()
            tb = np.array([ch.bound for ch in self.channels])
            e = int(np.argmax(outside))
            j, i = self.realization.edges[e]
            out.append(
                f"messages older than tau_bar on {int((outside > 0).sum())} edges "
                f"({j}->{i}: {int(outside[e])} steps, ages up to {int(ages[e])} > "
                f"tau_bar = {int(tb[e])})"
            )
        return out
