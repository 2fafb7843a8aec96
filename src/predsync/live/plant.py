"""The plant callback of an agent process: where a real sensor and actuator plug in.

An agent process asks its plant for the measurement of step ``k`` and hands it the input
``u_i(k)`` the node computed::

    meas = plant.measure()      # x_i(k) (state feedback) or y_i(k) (output feedback)
    u, outbox = node.step(k, inbox, meas)
    plant.actuate(u)            # apply u_i(k); a simulated plant steps to x_i(k + 1)

:class:`LinearPlant`, the default, simulates ``x_i(k+1) = A_i x_i(k) + B_i u_i(k)``
(eq. (1)), or a plant that is not the design model (docs/engine.md#plants): its own ``A``,
``B``, a saturation ``u_max``, an input disturbance ``w(k)`` and measurement noise ``n(k)``
(the sequences drawn before the run, as the simulation draws them), so that
``x(k+1) = A x + B (clip(u, -u_max, u_max) + w(k))`` and the node measures ``x + n(k)`` or
``C x + n(k)``. A user's plant is any object with ``measure()`` and ``actuate(u)``; if it also
has ``state()``, the run records the state it returns (else ``nan``). Give it to
``predsync live --plant MODULE:FACTORY`` with ``FACTORY(agent, A, B, C, x0, controller)``
returning the plant (see docs/live.md).

Examples
--------
>>> p = LinearPlant([[0.5]], [[1.0]], [[2.0]], [1.0], "output")
>>> p.measure()
array([2.])
>>> p.actuate(np.array([1.0])); p.state()
array([1.5])
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Protocol

import numpy as np

from predsync.core.errors import PredsyncError

__all__ = ["Plant", "LinearPlant", "PlaybackPlant", "plant_factory"]


class Plant(Protocol):
    """What an agent process needs of its plant."""

    def measure(self) -> np.ndarray:
        """``x_i(k)`` (state feedback) or ``y_i(k)`` (output feedback)."""

    def actuate(self, u: np.ndarray) -> None:
        """Apply ``u_i(k)``."""


class LinearPlant:
    """``x(k+1) = A x(k) + B (sat(u(k)) + w(k))``, ``y = C x`` (eq. (1)), simulated in the agent
    process.

    Parameters
    ----------
    A, B, C : array_like
        The plant (the true one when it is not the design model).
    x0 : array_like
    controller : {"state", "output"}
        What :meth:`measure` returns: ``x`` or ``C x``.
    u_max : float or (m,) array, optional
        Actuator saturation: the plant receives ``clip(u, -u_max, u_max)``.
    disturbance : (K+1, m) array, optional
        ``w(k)``, added to the saturated input of step ``k``.
    noise : (K+1, n or p) array, optional
        ``n(k)``, added to the measurement of step ``k``.

    Examples
    --------
    >>> p = LinearPlant([[1.0]], [[1.0]], [[1.0]], [0.0], u_max=0.5,
    ...                 disturbance=np.array([[0.1], [0.0]]), noise=np.array([[0.01], [0.0]]))
    >>> p.measure(); p.actuate(np.array([3.0])); p.state(), p.measure()
    array([0.01])
    (array([0.6]), array([0.6]))
    """

    def __init__(
        self, A, B, C, x0, controller: str = "state", *, u_max=None, disturbance=None, noise=None
    ) -> None:
        self.A = np.atleast_2d(np.asarray(A, dtype=float))
        self.B = np.atleast_2d(np.asarray(B, dtype=float))
        self.C = np.atleast_2d(np.asarray(C, dtype=float))
        self.x = np.array(x0, dtype=float).reshape(self.A.shape[0])
        self.controller = controller
        self.u_max = None if u_max is None else np.asarray(u_max, dtype=float)
        self.disturbance = None if disturbance is None else np.asarray(disturbance, dtype=float)
        self.noise = None if noise is None else np.asarray(noise, dtype=float)
        self.k = 0  # the step of the next measurement and actuation

    def measure(self) -> np.ndarray:
        """``x(k)`` for state feedback, ``C x(k)`` for output feedback (plus the noise ``n(k)``)."""
        meas = self.x.copy() if self.controller == "state" else self.C @ self.x
        if self.noise is not None and self.k < len(self.noise):
            meas = meas + self.noise[self.k]
        return meas

    def applied(self, u: np.ndarray) -> np.ndarray:
        """What the plant receives for the command ``u`` at the current step:
        ``sat(u) + w(k)``."""
        u = np.asarray(u, dtype=float)
        if self.u_max is not None:
            u = np.clip(u, -self.u_max, self.u_max)
        if self.disturbance is not None and self.k < len(self.disturbance):
            u = u + self.disturbance[self.k]
        return u

    def actuate(self, u: np.ndarray) -> None:
        """``x <- A x + B (sat(u) + w(k))``; the next step."""
        self.x = self.A @ self.x + self.B @ self.applied(u)
        self.k += 1

    def state(self) -> np.ndarray:
        """``x(k)``."""
        return self.x.copy()


class PlaybackPlant:
    """Plays back recorded measurements (``measure`` at step ``k`` is row ``k``); used to
    replay a run whose plant was the user's (a real actuator is never driven by a replay).

    Examples
    --------
    >>> p = PlaybackPlant(np.array([[1.0], [2.0]]), np.array([[3.0], [4.0]]))
    >>> p.measure(), p.state(); p.actuate(np.zeros(1)); p.measure()
    (array([1.]), array([3.]))
    array([2.])
    """

    def __init__(self, measurements: np.ndarray, states: np.ndarray | None = None) -> None:
        self.meas = np.asarray(measurements, dtype=float)
        self.states = None if states is None else np.asarray(states, dtype=float)
        self.k = 0

    def measure(self) -> np.ndarray:
        """The recorded measurement of the current step."""
        return self.meas[self.k].copy()

    def actuate(self, u: np.ndarray) -> None:
        """Nothing to drive: move on to the next step."""
        self.k += 1

    def state(self) -> np.ndarray:
        """The recorded state of the current step (``nan`` if none was recorded)."""
        if self.states is None:
            return np.full(self.meas.shape[1:], np.nan)
        return self.states[self.k].copy()


def plant_factory(name: str | None) -> Callable[..., Plant]:
    """``MODULE:FACTORY`` imported (``None``: :class:`LinearPlant`).

    Examples
    --------
    >>> plant_factory(None) is LinearPlant
    True
    >>> plant_factory("nosuchmodule:make")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.PredsyncError: --plant: cannot import module 'nosuchmodule' ...
    """
    if name is None:
        return LinearPlant
    mod, sep, attr = name.partition(":")
    if not sep or not mod or not attr:
        raise PredsyncError(f"--plant: expected MODULE:FACTORY, got {name!r}")
    try:
        module = importlib.import_module(mod)
    except ImportError as exc:
        raise PredsyncError(f"--plant: cannot import module {mod!r} ({exc})") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise PredsyncError(f"--plant: module {mod!r} has no callable {attr!r}")
    return factory
