"""What an agent may say about its own design and about its real plant.

Two optional parts of an ``[[agents]]`` table (docs/scenario-format.md):

* :class:`GainSpec` -- how *its* gains are designed when they are not given: LQR weights
  ``Q``, ``R`` (and ``Q_obs``, ``R_obs`` for the dual observer design), or closed-loop poles,
  discrete (``poles``, the eigenvalues of ``A + B K``) or continuous (``poles_c``, mapped by
  ``z = exp(s dt)``), and the same for the observer (``observer_poles``,
  ``observer_poles_c``: the eigenvalues of ``A - L C``). Flat keys of the agent's table.
* :class:`PlantSpec` -- the plant the agent really drives, when it is not the design model
  (docs/engine.md#plants): the table ``plant = {...}`` with a true model (``A``, ``B``, in
  the agent's own time: continuous for a continuous agent) or a seeded relative
  ``perturbation`` of the model's entries, an actuator saturation ``u_max``, an additive
  input disturbance (``disturbance``: the standard deviation of white noise held over each
  period; ``disturbance_bias``: a constant), measurement noise (``noise``: a standard
  deviation) and the ``seed`` of those draws.

The data here are checked by :func:`check_gain_spec` and :func:`check_plant_spec` (called by
:func:`predsync.scenario.checks.validate`); the design reads a :class:`GainSpec`
(:mod:`predsync.theory.design`), the engines a :class:`PlantSpec`
(:mod:`predsync.simulation.plants`); :mod:`predsync.scenario.toml_text` writes them.

Examples
--------
>>> g = gain_spec_from_table({"poles_c": [-1.0, [-2.0, 0.5], [-2.0, -0.5]]}, "agents[1]")
>>> check_gain_spec(g, "agents[1]", n=3, m=1, p=1, dt=0.1).discrete_poles(0.1).round(4)
array([0.9048+0.j    , 0.8177+0.0409j, 0.8177-0.0409j])
>>> plant_spec_from_table({"u_max": 2.0, "noise": 0.01}, "agents[1].plant")
PlantSpec(u_max=2.0, noise=0.01)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from predsync.core import validation
from predsync.scenario.convert import (
    MAX_ABS,
    as_matrix,
    as_vector,
    check_keys,
    describe,
    fail,
    finite,
    integer,
    shape_text,
)

__all__ = [
    "GAIN_KEYS",
    "PLANT_KEYS",
    "GainSpec",
    "PlantSpec",
    "gain_spec_from_table",
    "plant_spec_from_table",
    "check_gain_spec",
    "check_plant_spec",
    "parse_poles",
]

#: the design keys of an ``[[agents]]`` table (flat)
GAIN_KEYS: tuple[str, ...] = (
    "Q",
    "R",
    "Q_obs",
    "R_obs",
    "poles",
    "poles_c",
    "observer_poles",
    "observer_poles_c",
)
#: the keys of an agent's ``plant`` table
PLANT_KEYS: tuple[str, ...] = (
    "A",
    "B",
    "perturbation",
    "u_max",
    "disturbance",
    "disturbance_bias",
    "noise",
    "seed",
)


def _design_method(poles: Sequence[Any], weights: Sequence[Any], default: str) -> str:
    """``"place"`` when some of ``poles`` are given, ``"lqr"`` when some of ``weights``
    are, else ``default``."""
    if any(x is not None for x in poles):
        return "place"
    if any(x is not None for x in weights):
        return "lqr"
    return default


@dataclass(frozen=True, eq=False)
class GainSpec:
    """How one agent's missing gains are designed (module docstring). ``None``: the
    protocol's default (``gain_method``, ``q_weight``, ``r_weight``)."""

    Q: Any = None
    R: Any = None
    Q_obs: Any = None
    R_obs: Any = None
    poles: Any = None
    poles_c: Any = None
    observer_poles: Any = None
    observer_poles_c: Any = None

    def given(self) -> dict[str, Any]:
        """The keys that are set."""
        return validation.given_fields(self)

    def method(self, default: str) -> str:
        """``"place"`` when poles are given for ``K``, ``"lqr"`` when weights are, else
        ``default``."""
        return _design_method((self.poles, self.poles_c), (self.Q, self.R), default)

    def observer_method(self, default: str) -> str:
        """:meth:`method` of the observer gain ``L``."""
        poles = (self.observer_poles, self.observer_poles_c)
        return _design_method(poles, (self.Q_obs, self.R_obs), default)

    def discrete_poles(self, dt: float | None, observer: bool = False) -> np.ndarray | None:
        """The poles of ``A + B K`` (``observer``: of ``A - L C``) in the z-plane: as given,
        or ``exp(s dt)`` of the continuous ones; ``None`` when none are given."""
        z = self.observer_poles if observer else self.poles
        s = self.observer_poles_c if observer else self.poles_c
        if z is not None:
            return np.asarray(z, dtype=complex)
        if s is not None and dt is not None:
            return np.exp(np.asarray(s, dtype=complex) * dt)
        return None


@dataclass(frozen=True, eq=False)
class PlantSpec:
    """The plant an agent really drives (module docstring); every field optional."""

    A: Any = None
    B: Any = None
    perturbation: Any = None
    u_max: Any = None
    disturbance: Any = None
    disturbance_bias: Any = None
    noise: Any = None
    seed: Any = None

    def given(self) -> dict[str, Any]:
        """The keys that are set."""
        return validation.given_fields(self)

    @property
    def mismatch(self) -> bool:
        """Whether the plant's model differs from the design's (``A``, ``B`` or a
        perturbation)."""
        return self.A is not None or self.B is not None or bool(self.perturbation)

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={_short(v)}" for k, v in self.given().items())
        return f"PlantSpec({inner})"


def _short(v: Any) -> str:
    if isinstance(v, np.ndarray):
        return f"<{shape_text(v) if v.ndim == 2 else len(v)} array>"
    return repr(v)


def parse_poles(value: Any, where: str) -> np.ndarray:
    """Poles as a complex vector: numbers, ``[re, im]`` pairs (TOML has no complex
    numbers) or Python complex numbers.

    Examples
    --------
    >>> parse_poles([0.5, [0.2, 0.1], complex(0.2, -0.1)], "agents[1].poles")
    array([0.5+0.j , 0.2+0.1j, 0.2-0.1j])
    >>> parse_poles([[0.2]], "agents[1].poles")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.ScenarioError: agents[1].poles: entry 1: expected a number, [re, im] ...
    """
    if isinstance(value, np.ndarray) and value.ndim == 1:
        value = value.tolist()
    if not isinstance(value, Sequence) or isinstance(value, str | bytes) or not value:
        raise fail(
            f"{where}: expected a non-empty list of poles (numbers or [re, im] pairs), got "
            f"{describe(value)}"
        )
    out = []
    for k, x in enumerate(value, 1):
        if isinstance(x, complex | np.complexfloating):
            z = complex(x)
        elif validation.is_number(x):
            z = complex(validation.to_float(x), 0.0)
        elif (
            isinstance(x, Sequence)
            and not isinstance(x, str)
            and len(x) == 2
            and all(validation.is_number(c) for c in x)
        ):
            z = complex(validation.to_float(x[0]), validation.to_float(x[1]))
        else:
            raise fail(
                f"{where}: entry {k}: expected a number, [re, im] or a complex number, got "
                f"{describe(x)}"
            )
        if not (np.isfinite(z.real) and np.isfinite(z.imag)) or abs(z) > MAX_ABS:
            raise fail(f"{where}: entry {k}: expected a finite pole, got {z}")
        out.append(z)
    return np.array(out, dtype=complex)


def _check_poles(z: np.ndarray, where: str, n: int, continuous: bool) -> np.ndarray:
    if z.size != n:
        raise fail(f"{where}: expected {n} poles (n = {n} states), got {z.size}")
    if continuous and not (z.real < 0).all():
        bad = z[~(z.real < 0)][0]
        raise fail(
            f"{where}: expected continuous-time poles with negative real part (stable), got {bad}"
        )
    if not continuous and not (np.abs(z) < 1).all():
        bad = z[~(np.abs(z) < 1)][0]
        raise fail(
            f"{where}: expected discrete-time poles inside the unit circle (|z| < 1), got {bad}; "
            "continuous-time poles go in poles_c"
        )
    conj = np.sort_complex(np.conj(z))
    if not np.allclose(np.sort_complex(z), conj, rtol=1e-12, atol=1e-12):
        raise fail(f"{where}: expected complex poles in conjugate pairs (the gains are real)")
    return z


def gain_spec_from_table(t: Mapping, where: str) -> GainSpec | None:
    """The design keys of an ``[[agents]]`` table (or dict) as a :class:`GainSpec`, unchecked;
    ``None`` when the table has none."""
    vals = {k: t[k] for k in GAIN_KEYS if k in t and t[k] is not None}
    return GainSpec(**vals) if vals else None


def plant_spec_from_table(value: Any, where: str) -> PlantSpec | None:
    """An agent's ``plant`` table (or dict, or a :class:`PlantSpec`), unchecked."""
    if value is None or isinstance(value, PlantSpec):
        return value
    if not isinstance(value, Mapping):
        raise fail(
            f"{where}: expected a table (plant = {{A = ..., B = ..., u_max = ..., ...}}), got "
            f"{describe(value)}"
        )
    check_keys(value, PLANT_KEYS, where)
    return PlantSpec(**dict(value))


def check_gain_spec(
    spec: GainSpec | None, where: str, *, n: int, m: int, p: int, dt: float | None
) -> GainSpec | None:
    """A :class:`GainSpec` checked and normalised (arrays, shapes, poles), or ``None``."""
    if spec is None:
        return None
    if not isinstance(spec, GainSpec):
        raise fail(f"{where}.gains: expected a GainSpec, got {type(spec).__name__}")
    vals: dict[str, Any] = {}
    for key, size in (("Q", n), ("R", m), ("Q_obs", n), ("R_obs", p)):
        M = getattr(spec, key)
        if M is None:
            continue
        M = as_matrix(M, f"{where}.{key}")
        if M.shape != (size, size):
            raise fail(f"{where}.{key}: expected shape {size}x{size}, got {shape_text(M)}")
        if not np.allclose(M, M.T, rtol=1e-12, atol=0.0):
            raise fail(f"{where}.{key}: expected a symmetric matrix")
        eig = np.linalg.eigvalsh((M + M.T) / 2)
        positive = key in ("R", "R_obs")
        if not (eig.min() > 0 if positive else eig.min() >= -1e-12 * max(1.0, eig.max())):
            what = "positive definite" if positive else "positive semidefinite"
            raise fail(f"{where}.{key}: expected a {what} matrix, got eigenvalue {eig.min():.3g}")
        vals[key] = M
    for key, cont in (
        ("poles", False),
        ("poles_c", True),
        ("observer_poles", False),
        ("observer_poles_c", True),
    ):
        val = getattr(spec, key)
        if val is None:
            continue
        if cont and dt is None:
            raise fail(
                f"{where}.{key}: continuous-time poles need the sampling period dt (they are "
                "mapped by z = exp(s dt)); give discrete ones in "
                f"{key.removesuffix('_c')}"
            )
        vals[key] = _check_poles(parse_poles(val, f"{where}.{key}"), f"{where}.{key}", n, cont)
    for a, b, what in (
        ("poles", "poles_c", "K"),
        ("observer_poles", "observer_poles_c", "L"),
    ):
        if a in vals and b in vals:
            raise fail(f"{where}: expected one of {a} and {b} (the poles of {what}), got both")
    for poles, weights, what in (
        (("poles", "poles_c"), ("Q", "R"), "K"),
        (("observer_poles", "observer_poles_c"), ("Q_obs", "R_obs"), "L"),
    ):
        pk = [k for k in poles if k in vals]
        wk = [k for k in weights if k in vals]
        if pk and wk:
            raise fail(
                f"{where}: {pk[0]} (pole placement) and {wk[0]} (LQR) both design {what}; expected "
                "one of them"
            )
    return GainSpec(**vals)


def _positive_vector(value: Any, where: str, size: int, *, zero: bool) -> Any:
    """A scalar or a vector of ``size`` entries, each ``> 0`` (``>= 0`` with ``zero``)."""
    if validation.is_number(value) and not isinstance(value, bool):
        x = finite(value, where)
        if not (x >= 0 if zero else x > 0):
            raise fail(f"{where}: expected a number {'>= 0' if zero else '> 0'}, got {value}")
        return x
    v = as_vector(value, where)
    if v.size != size:
        raise fail(f"{where}: expected a number or {size} entries, got {v.size}")
    if not ((v >= 0) if zero else (v > 0)).all():
        raise fail(f"{where}: expected entries {'>= 0' if zero else '> 0'}")
    return v


def check_plant_spec(
    spec: PlantSpec | None, where: str, *, n: int, m: int, continuous: bool
) -> PlantSpec | None:
    """A :class:`PlantSpec` checked and normalised, or ``None``. ``A`` (``n x n``), ``B``
    (``n x m``) are in the agent's own time (continuous for a continuous agent). The
    measurement noise ``noise`` is a number or a vector; its size is checked when the
    controller is known (``n`` for state feedback, ``p`` for output feedback)."""
    if spec is None:
        return None
    if not isinstance(spec, PlantSpec):
        raise fail(f"{where}: expected a PlantSpec or a table, got {type(spec).__name__}")
    vals: dict[str, Any] = {}
    for key, shape in (("A", (n, n)), ("B", (n, m))):
        M = getattr(spec, key)
        if M is None:
            continue
        M = as_matrix(M, f"{where}.{key}")
        if M.shape != shape:
            time = "continuous-time " if continuous else ""
            raise fail(
                f"{where}.{key}: expected the {time}plant's {key}, shape {shape[0]}x{shape[1]} "
                f"like the agent's, got {shape_text(M)}"
            )
        vals[key] = M
    if spec.perturbation is not None:
        x = finite(spec.perturbation, f"{where}.perturbation")
        if not 0 <= x < 1:
            raise fail(
                f"{where}.perturbation: expected a relative perturbation in [0, 1) (0.1: every "
                f"entry of the model within +-10 %), got {spec.perturbation}"
            )
        if x and ("A" in vals or "B" in vals):
            raise fail(f"{where}: expected A, B or a perturbation of the model, got both")
        vals["perturbation"] = x
    if spec.u_max is not None:
        vals["u_max"] = _positive_vector(spec.u_max, f"{where}.u_max", m, zero=False)
    if spec.disturbance is not None:
        vals["disturbance"] = _positive_vector(
            spec.disturbance, f"{where}.disturbance", m, zero=True
        )
    if spec.disturbance_bias is not None:
        b = spec.disturbance_bias
        vals["disturbance_bias"] = (
            finite(b, f"{where}.disturbance_bias")
            if validation.is_number(b) and not isinstance(b, bool)
            else as_vector(b, f"{where}.disturbance_bias")
        )
        if isinstance(vals["disturbance_bias"], np.ndarray) and vals["disturbance_bias"].size != m:
            raise fail(
                f"{where}.disturbance_bias: expected a number or {m} entries, got "
                f"{vals['disturbance_bias'].size}"
            )
    if spec.noise is not None:
        noise = spec.noise
        if validation.is_number(noise) and not isinstance(noise, bool):
            vals["noise"] = _positive_vector(noise, f"{where}.noise", 1, zero=True)
        else:
            v = as_vector(noise, f"{where}.noise")
            if not (v >= 0).all():
                raise fail(f"{where}.noise: expected entries >= 0")
            vals["noise"] = v
    if spec.seed is not None:
        vals["seed"] = integer(spec.seed, f"{where}.seed", minimum=0, maximum=2**63 - 1)
    return PlantSpec(**vals) if vals else None
