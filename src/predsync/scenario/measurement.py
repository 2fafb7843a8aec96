"""A real measurement, shipped: Cyclone DDS under emulated loss, and the channels derived from it
(docs/traces.md#the-shipped-measurement).

The data (``predsync/data/tsc_rmw_mininet_cyclonedds``, see ``predsync/data/SOURCE.md``; MIT
licence, "Copyright (c) 2020 Open Robotics", the ROS 2 TSC middleware report) are
ApexAI ``performance_test`` logs of the ROS 2 middleware report's Mininet experiments:
``rmw_cyclonedds_cpp``, 1 kB messages (``Array1k``) at 30 Hz, reliable / volatile /
keep-last 10, 1000 Mbit/s, 0 ms added delay, and 0, 10, 20, 30 % emulated packet loss; ten
15-second runs each, one publisher and one subscriber process. The logs are **per-second
aggregates**, not per message: per second, the subscriber's ``received``, ``lost`` (sequence
gaps) and latency ``min, max, mean, variance``.

Units (checked, :func:`check_variance_units`): min/max/mean are ms; the column
``latency_variance (ms)`` is the variance in s^2 multiplied by 1000 (performance_test prints
``variance_s2 * 1000.0``, the ns-to-ms factor applied once to a squared quantity), so
``variance_ms2 = 1000 * value``. With that factor every row obeys the Bhatia--Davis bound
``var <= (max - mean)(mean - min)``; read as ms^2 directly, the variance would be far too
small for the rows' spread.

Derivation of a per-message channel (:func:`derive_channel`)
------------------------------------------------------------
**Latency.** Each second with ``n`` received messages is a sample of ``n`` latencies of
which we know the smallest, the largest, the mean and the (sample, ``n - 1``) variance.
Model: one message at ``min``, one at ``max`` (they were observed), and the other ``n - 2``
(the *interior*) with the mean and variance they must have for the row's to hold,
``m' = (n mean - min - max) / (n - 2)``, ``v' = (S2 - min^2 - max^2) / (n - 2) - m'^2`` with
``S2 = (n - 1) var + n mean^2``, distributed as the **maximum-entropy** law on
``[min, max]`` with that mean and variance (:func:`maxent_density`: ``p ~ exp(l1 x + l2 x^2)``,
a truncated Gaussian, U-shaped or exponential-like when the variance is large): the least
committal shape the four numbers allow. (``n = 1``: a point at the mean; ``n = 2``: the two
points; ``v' <= 0`` from the printed rounding: a point at ``m'``. ``shape="lognormal"``
uses a shifted lognormal ``min + LN`` instead.) The channel's latency CDF is the mixture of
all seconds weighted by their message counts, inverted on a fine grid into the 101-point
quantile table of :mod:`fit`.

*Validation on synthetic data* (``tests/test_mininet.py``: per-message traces at 30 Hz,
aggregated per second exactly as performance_test does, then derived): the derived table
is within a KS distance of 0.03 of the true per-message latencies for lognormal and gamma
latencies (lognormal interiors: 0.07-0.09). It **cannot** recover a bimodal law -- say 88 %
of messages at 0.45 ms and 12 % retransmitted 80-300 ms late, which is how reliable DDS over a
lossy link plausibly behaves: KS 0.63, the fast cluster smeared over tens of ms. Four
moments per second do not identify the shape. So for the lossy levels trust the table's
mean, spread and maximum (exact by construction), not its median: the per-second means at
10 % loss (3.7-58 ms) are consistent with a mostly-sub-millisecond channel plus
retransmissions; only a per-message trace can tell.

**Loss.** performance_test counts a loss when a sequence number is skipped, in the second
in which the next message arrives. What is not channel loss is left out: messages of
unknown fate (before the first and after the last delivery), runs in which the subscriber
received nothing (discovery never completed under loss: 4 of the 10 runs at 30 %,
``runs_without_data``), and the gap counted in a run's first second with a delivery
(``startup_lost``): the messages published before the subscriber matched. Under loss,
discovery itself is slow -- at 20 % one run's subscriber first received in second 11 and
counted a gap of 307, the ~300 messages published until then -- and these start-up gaps are
most of the ``lost`` column (87 of 88 at 10 %, 1108 of 1317 at 20 %, 1715 of 1971 at 30 %).

The chosen loss model (``loss``) is the **method of moments** on the per-second counts
(:func:`gilbert_from_counts`): for predsync's chain (bad = lost) with
``lambda = 1 - p_gb - p_bg`` and stationary loss ``pi``, the losses among ``n`` consecutive
messages have variance
``n pi (1 - pi) [(1 + lambda)/(1 - lambda) - 2 lambda (1 - lambda^n) / (n (1 - lambda)^2)]``
(``Cov(X_s, X_{s+k}) = pi (1 - pi) lambda^k``); ``pi`` is the pooled loss fraction,
``lambda`` matches that to the dispersion of the per-second counts *within* runs (about each
run's own fraction, so differences between runs are not read as bursts), then
``p_gb = pi (1 - lambda)``, ``p_bg = (1 - pi)(1 - lambda)``; Bernoulli unless the dispersion
index exceeds the 99th percentile of its chi-square law. It needs no assumption on where in
a second the losses fell. Two per-message reconstructions bracket it, fitted by
:func:`fit.fit_loss_runs` as traces are (closed-form MLE, BIC): ``loss_sequence``, each
second's losses as one contiguous run before its deliveries (the burstiest placement;
reliable DDS drops runs of samples when its keep-last-10 history overflows), and
``loss_scattered``, each second's losses at random among its messages (the least bursty).
On synthetic Gilbert--Elliott losses the moments estimate is within about 10 % of the truth
for mean bursts of 2-3 messages and about 25 % low for bursts of 10 (a third of a second);
the contiguous one is biased the same way and more, the scattered one far less bursty.

``predsync trace fit cyclonedds-mininet`` prints the derived channels;
``predsync/data/cyclonedds_mininet_channels.json`` holds them (:func:`shipped_channels`,
what :func:`fitted_channel` reads; a test derives them again).

Examples
--------
>>> runs = load_runs()
>>> sorted({r.loss_pct for r in runs}), len(runs)
([0, 10, 20, 30], 40)
>>> ch = derive_channel([r for r in runs if r.loss_pct == 10])
>>> ch.loss.model, ch.loss.lost, ch.loss.messages, ch.startup_lost
('bernoulli', 1, 4209, 87)
>>> round(float(ch.quantiles_s[-1]) * 1e3, 1)
321.1
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import optimize, stats

from predsync.core.errors import TraceError
from predsync.scenario.fit import QUANTILE_LEVELS, LossFit, fit_loss_runs

__all__ = [
    "DATA",
    "NAME",
    "CHANNELS_JSON",
    "shipped_channels",
    "fitted_channel",
    "derive_all",
    "format_channels",
    "VARIANCE_TO_MS2",
    "RunLog",
    "read_perf_log",
    "load_runs",
    "check_variance_units",
    "latency_mixture_cdf",
    "gilbert_from_counts",
    "loss_sequence",
    "AggregateLoss",
    "DerivedChannel",
    "derive_loss",
    "derive_channel",
]

Array = np.ndarray
#: the shipped slice of the measurement
DATA = Path(__file__).resolve().parents[1] / "data" / "tsc_rmw_mininet_cyclonedds"
#: the derived channels, as :func:`derive_all` gives them
CHANNELS_JSON = DATA.parent / "cyclonedds_mininet_channels.json"
#: the name ``predsync trace fit`` knows the measurement by
NAME = "cyclonedds-mininet"
#: ``latency_variance (ms)`` times this is the variance in ms^2
VARIANCE_TO_MS2 = 1000.0
_COLS = {
    "received": "received",
    "sent": "sent",
    "lost": "lost",
    "min": "latency_min (ms)",
    "max": "latency_max (ms)",
    "mean": "latency_mean (ms)",
    "var": "latency_variance (ms)",
    "t": "T_experiment",
}


@dataclass(frozen=True, eq=False)
class RunLog:
    """One run: its configuration and the subscriber's and publisher's per-second rows.

    ``sub`` and ``pub`` map ``received, sent, lost, min, max, mean, var, t`` to arrays
    (latencies in ms; ``var`` as printed, see :data:`VARIANCE_TO_MS2`).
    """

    loss_pct: int
    run: str
    config: dict[str, Any]
    sub: dict[str, Array]
    pub: dict[str, Array]


def read_perf_log(path: str | Path) -> tuple[dict[str, str], dict[str, Array]]:
    """A performance_test log: its ``key: value`` header and its per-second columns.

    Returns
    -------
    header : dict of str
    rows : dict of str -> float array
        The columns of :data:`_COLS` by short name (``inf``/``-nan`` kept as numbers).
    """
    text = Path(path).read_text().splitlines()
    try:
        start = text.index("---EXPERIMENT-START---")
    except ValueError:
        raise TraceError(
            f"{path}: no ---EXPERIMENT-START--- line (not a performance_test log)"
        ) from None
    header = {}
    for line in text[:start]:
        if ": " in line:
            k, v = line.split(": ", 1)
            header[k.strip()] = v.strip()
    names = [c.strip() for c in text[start + 1].split(",")]
    body = [
        [c.strip() for c in line.split(",")][: len(names)]
        for line in text[start + 2 :]
        if line.strip()
    ]
    cols: dict[str, Array] = {}
    for short, name in _COLS.items():
        col = names.index(name)
        cols[short] = np.array([float(r[col]) for r in body], dtype=np.float64)
    return header, cols


def load_runs(root: str | Path = DATA) -> list[RunLog]:
    """Every run under ``root`` (``<experiment>/runNN/{experiment_config.json, sub_log_*,
    pub_log_*}``), sorted by loss and run."""
    out = []
    for cfg in sorted(Path(root).glob("*/run*/experiment_config.json")):
        d = cfg.parent
        config = json.loads(cfg.read_text())
        (sub,) = d.glob("sub_log_*")
        (pub,) = d.glob("pub_log_*")
        out.append(RunLog(int(config["loss"]), d.name, config, read_perf_log(sub)[1],
                          read_perf_log(pub)[1]))  # fmt: skip
    return sorted(out, key=lambda r: (r.loss_pct, r.run))


def _rows(runs: Sequence[RunLog]) -> dict[str, Array]:
    keys = ("received", "lost", "min", "max", "mean", "var")
    return {k: np.concatenate([r.sub[k] for r in runs]) for k in keys}


def check_variance_units(runs: Sequence[RunLog]) -> dict[str, float]:
    """The fraction of rows (``received >= 2``) within the Bhatia--Davis bound
    ``var <= (max - mean)(mean - min)`` (5 % slack for the 4 printed digits), with the
    printed variance read as ms^2 times 1 (as labelled), 1000 (performance_test's factor)
    and 1e6, and the fraction above the smallest variance the extremes force,
    ``((max - mean)^2 + (mean - min)^2) / n`` (population)."""
    x = _rows(runs)
    ok = x["received"] >= 2
    n, lo, hi, m, v = (x[k][ok] for k in ("received", "min", "max", "mean", "var"))
    bd = (hi - m) * (m - lo)
    floor = ((hi - m) ** 2 + (m - lo) ** 2) / n
    out = {}
    for f in (1.0, VARIANCE_TO_MS2, 1e6):
        pop = v * f * (n - 1) / n
        out[f"x{f:g}: within upper bound"] = float(np.mean(pop <= 1.05 * bd + 1e-12))
        out[f"x{f:g}: above lower bound"] = float(np.mean(pop >= 0.95 * floor - 1e-12))
    return out


# --------------------------------------------------------------------------- latency


def _second_parts(
    n: Array, lo: Array, hi: Array, mean: Array, var_ms2: Array
) -> tuple[Array, Array, Array, Array, Array]:
    """Per row: the weight, mean and variance of the interior part (the ``n - 2`` messages
    between the anchors at ``min`` and ``max``), and the point masses ``(weights,
    locations)`` (ms). Rows with ``n = 0`` get no weight; an interior whose variance is not
    positive (rounding of the printed digits) becomes a point mass at its mean."""
    rows = n.size
    w_in = np.zeros(rows)
    m_in = np.zeros(rows)
    v_in = np.zeros(rows)
    pts_w: list[float] = []
    pts_x: list[float] = []
    for r in range(rows):
        k = int(n[r])
        if k <= 0:
            continue
        if k == 1:
            pts_w.append(1.0)
            pts_x.append(float(mean[r]))
            continue
        pts_w += [1.0, 1.0]
        pts_x += [float(lo[r]), float(hi[r])]
        if k == 2:
            continue
        m2 = (k * mean[r] - lo[r] - hi[r]) / (k - 2)
        s2 = (k - 1) * var_ms2[r] + k * mean[r] ** 2
        v2 = (s2 - lo[r] ** 2 - hi[r] ** 2) / (k - 2) - m2**2
        m2 = min(max(m2, lo[r]), hi[r])
        bound = (hi[r] - m2) * (m2 - lo[r])  # Bhatia--Davis: the most variance [min, max] allows
        if v2 <= 1e-9 * max(bound, 1e-30) or m2 <= lo[r] or m2 >= hi[r]:
            pts_w.append(k - 2.0)
            pts_x.append(float(m2))
            continue
        w_in[r], m_in[r], v_in[r] = k - 2.0, m2, min(v2, 0.999 * bound)
    return w_in, m_in, v_in, np.array(pts_w), np.array(pts_x)


_Z = np.linspace(0.0, 1.0, 4001)
_ZW = np.full(_Z.size, 1.0 / (_Z.size - 1))
_ZW[[0, -1]] /= 2


def maxent_densities(mu1: Array, mu2: Array, iters: int = 100) -> Array:
    """Maximum-entropy laws on ``[0, 1]`` with ``E z = mu1``, ``E z^2 = mu2`` (one per row):
    ``p(z) ~ exp(l1 z + l2 z^2)`` (a truncated Gaussian, U-shaped or exponential-like when
    the variance is large), as probabilities on the grid :data:`_Z`, ``(rows, len(_Z))``.
    Damped Newton on the convex dual ``log Z(l) - l . mu``, all rows at once."""
    mu = np.stack([np.atleast_1d(mu1), np.atleast_1d(mu2)], axis=1).astype(np.float64)
    rows = mu.shape[0]
    F = np.stack([_Z, _Z * _Z])  # (2, g)
    logw = np.log(_ZW)

    def dual(lam: Array, mu: Array) -> tuple[Array, Array]:
        e = lam @ F + logw
        c = e.max(axis=1, keepdims=True)
        p = np.exp(e - c)
        tot = p.sum(axis=1, keepdims=True)
        return np.log(tot[:, 0]) + c[:, 0] - np.sum(lam * mu, axis=1), p / tot

    lam = np.zeros((rows, 2))
    val, p = dual(lam, mu)
    act = np.arange(rows)
    for _ in range(iters):
        pa, ma = p[act], mu[act]
        m = pa @ F.T  # (k, 2)
        g = m - ma
        todo = np.abs(g).max(axis=1) >= 1e-11
        act, pa, ma, m, g = act[todo], pa[todo], ma[todo], m[todo], g[todo]
        if act.size == 0:
            break
        E2 = (pa * F[0]) @ F.T  # E[z f], E[z^2 f]
        E4 = (pa * F[1]) @ F.T
        H = np.stack([E2, E4], axis=1) - m[:, :, None] * m[:, None, :]
        H += 1e-14 * np.eye(2)
        step = np.linalg.solve(H, g[:, :, None])[:, :, 0]
        dec = np.sum(g * step, axis=1)
        t = np.ones(act.size)
        la, va = lam[act], val[act]
        nv, npr = dual(la - step, ma)
        for _ in range(40):  # backtrack only the rows that need it
            bad = ~(nv <= va - 1e-4 * t * dec)
            if not bad.any():
                break
            t[bad] /= 2
            nv_b, np_b = dual(la[bad] - t[bad, None] * step[bad], ma[bad])
            nv[bad], npr[bad] = nv_b, np_b
        lam[act] = la - t[:, None] * step
        val[act], p[act] = nv, npr
    return p


def maxent_density(mu1: float, mu2: float) -> Array:
    """:func:`maxent_densities` for one ``(mu1, mu2)``: probabilities on :data:`_Z`."""
    return maxent_densities(np.array([mu1]), np.array([mu2]))[0]


def _interior_cdfs(shape: str, a: Array, b: Array, m: Array, v: Array, grid: Array) -> Array:
    """Sum over interiors of ``w_r F_r(grid)`` is built by the caller; this returns, per
    interior, its CDF evaluated where needed (``(rows, len(grid))``, float32 to save memory)."""
    out = np.zeros((a.size, grid.size), dtype=np.float32)
    if shape == "lognormal":  # min + LN, moment-matched, truncated at max
        for r in range(a.size):
            s_2 = math.log1p(v[r] / (m[r] - a[r]) ** 2)
            dist = stats.lognorm(math.sqrt(s_2), loc=a[r],
                                 scale=math.exp(math.log(m[r] - a[r]) - s_2 / 2))  # fmt: skip
            out[r] = np.clip(dist.cdf(grid) / dist.cdf(b[r]), 0.0, 1.0)
        return out
    mu1 = (m - a) / (b - a)
    p = maxent_densities(mu1, v / (b - a) ** 2 + mu1 * mu1)
    cdf = np.concatenate([np.zeros((a.size, 1)), np.cumsum((p[:, 1:] + p[:, :-1]) / 2, axis=1)],
                         axis=1)  # fmt: skip
    cdf /= cdf[:, -1:]
    for r in range(a.size):
        out[r] = np.interp((grid - a[r]) / (b[r] - a[r]), _Z, cdf[r], left=0.0, right=1.0)
    return out


def latency_mixture_cdf(
    runs: Sequence[RunLog], grid_points: int = 20_000, shape: str = "maxent"
) -> tuple[Array, Array, int]:
    """The derived per-message latency CDF (ms) of ``runs`` on a grid.

    Parameters
    ----------
    runs : sequence of RunLog
    grid_points : int
    shape : ``"maxent"`` or ``"lognormal"``
        The interior part of each second: the maximum-entropy distribution on
        ``[min, max]`` with its mean and variance, or a shifted lognormal.

    Returns
    -------
    x : (g,) float array
        Grid (ms): geometric between the smallest and largest latency, plus every point mass.
    F : (g,) float array
        The mixture CDF at ``x`` (right-continuous: point masses included at their location).
    messages : int
        The received messages the mixture stands for.
    """
    if shape not in ("maxent", "lognormal"):
        raise TraceError(f"shape: expected 'maxent' or 'lognormal', got {shape!r}")
    x = _rows(runs)
    n = x["received"]
    var = np.nan_to_num(x["var"], nan=0.0, posinf=0.0, neginf=0.0) * VARIANCE_TO_MS2
    w_in, m_in, v_in, pw, px = _second_parts(n, x["min"], x["max"], x["mean"], var)
    total = float(w_in.sum() + pw.sum())
    has = n > 0
    lo_all, hi_all = float(x["min"][has].min()), float(x["max"][has].max())
    grid = np.unique(np.concatenate([np.geomspace(lo_all, hi_all, grid_points), px]))
    order = np.argsort(px)
    F = np.cumsum(np.bincount(np.searchsorted(grid, px[order]), pw[order], grid.size))
    lo, hi = x["min"], x["max"]
    rows = np.flatnonzero(w_in > 0)
    for c0 in range(0, rows.size, 256):  # interiors in blocks (memory)
        rr = rows[c0 : c0 + 256]
        cdfs = _interior_cdfs(shape, lo[rr], hi[rr], m_in[rr], v_in[rr], grid)
        F += w_in[rr] @ cdfs.astype(np.float64)
    return grid, F / total, int(round(total))


def quantile_table(grid: Array, F: Array, levels: Array = QUANTILE_LEVELS) -> Array:
    """``F^-1(level) = min {x : F(x) >= level}`` on the grid (``levels[0]``: the minimum)."""
    idx = np.searchsorted(F, np.asarray(levels) - 1e-12, side="left")
    q = grid[np.minimum(idx, grid.size - 1)]
    q[0] = grid[0]
    q[-1] = grid[-1]
    return np.maximum.accumulate(q)


# --------------------------------------------------------------------------- loss


def _window_factor(n: Array, lam: float) -> Array:
    """``Var(losses in n) / (n pi (1 - pi))`` for the chain with ``lambda``."""
    if lam == 0:
        return np.ones_like(n, dtype=float)
    return (1 + lam) / (1 - lam) - 2 * lam * (1 - lam**n) / (n * (1 - lam) ** 2)


@dataclass(frozen=True)
class AggregateLoss:
    """Loss from per-window counts: pooled rate, dispersion, and the chosen model.

    ``p`` is predsync's ``loss`` key (Bernoulli: the rate; Gilbert--Elliott: 0).
    """

    model: str
    rate: float
    p: float
    p_good_to_bad: float | None
    p_bad_to_good: float | None
    dispersion: float
    p_value: float
    windows: int
    messages: int
    lost: int

    @property
    def mean_burst(self) -> float | None:
        """``1 / p_bad_to_good`` (Bernoulli: ``1 / (1 - p)``)."""
        if self.p_bad_to_good:
            return 1.0 / self.p_bad_to_good
        return 1.0 / (1.0 - self.p) if 0 < self.p < 1 else None

    def to_dict(self) -> dict[str, Any]:
        """The loss dict of :mod:`fit`'s edge dicts, plus the dispersion statistics."""
        return {
            "model": self.model,
            "p": self.p,
            "p_good_to_bad": self.p_good_to_bad,
            "p_bad_to_good": self.p_bad_to_good,
            "mean_burst": self.mean_burst,
            "rate": self.rate,
            "dispersion_index": self.dispersion,
            "dispersion_p_value": self.p_value,
            "windows": self.windows,
            "messages": self.messages,
            "lost": self.lost,
        }


def gilbert_from_counts(
    n: Array, lost: Array, groups: Array | None = None, alpha: float = 0.01
) -> AggregateLoss:
    """predsync's Gilbert--Elliott chain (bad = lost) from per-window message and loss counts,
    by the method of moments (module docstring); Bernoulli unless overdispersed at ``alpha``.

    Parameters
    ----------
    n, lost : int arrays
        Messages and losses per window (windows with ``n = 0`` are ignored).
    groups : int array, optional
        A group (run) per window: the dispersion is then measured *within* groups, about
        each group's own loss fraction (each group's squared residuals scaled by
        ``T_g / (T_g - 1)`` for the fraction estimated from them; groups with no loss or no
        delivery carry no information and are skipped), so differences between runs are not
        read as bursts. The rate is pooled over all windows.
    alpha : float
        Level of the chi-square dispersion test.
    """
    n = np.asarray(n, dtype=float)
    L = np.asarray(lost, dtype=float)
    g = np.zeros(n.size, dtype=np.int64) if groups is None else np.asarray(groups)
    keep = n > 0
    n, L, g = n[keep], L[keep], g[keep]
    N, K = float(n.sum()), float(L.sum())
    T = int(n.size)
    pi = K / N if N else 0.0
    bern = AggregateLoss("bernoulli", pi, pi, None, None, float("nan"), float("nan"), T,
                         int(N), int(K))  # fmt: skip
    if pi <= 0 or pi >= 1 or T < 2:
        return bern
    index = 0.0
    target = 0.0
    dof = 0
    rows_n: list[Array] = []
    rows_w: list[float] = []
    for grp in np.unique(g):
        sel = g == grp
        ng, Lg = n[sel], L[sel]
        pg = Lg.sum() / ng.sum()
        Tg = int(sel.sum())
        if pg <= 0 or pg >= 1 or Tg < 2:
            continue
        r2 = (Lg - pg * ng) ** 2 * (Tg / (Tg - 1))
        index += float(np.sum(r2 / (ng * pg * (1 - pg))))
        target += float(r2.sum())
        dof += Tg - 1
        rows_n.append(ng)
        rows_w.append(pg * (1 - pg))
    if dof == 0:
        return bern
    p_value = float(stats.chi2.sf(index, dof))
    disp = index / dof

    def excess(lam: float) -> float:
        return sum(w * float(np.sum(ng * _window_factor(ng, lam)))
                   for ng, w in zip(rows_n, rows_w, strict=True)) - target  # fmt: skip

    if p_value >= alpha or excess(0.0) >= 0:
        return AggregateLoss("bernoulli", pi, pi, None, None, disp, p_value, T, int(N), int(K))
    hi = 1 - 1e-9
    lam = hi if excess(hi) < 0 else optimize.brentq(excess, 0.0, hi, xtol=1e-12)
    pgb = pi * (1 - lam)
    pbg = (1 - pi) * (1 - lam)
    return AggregateLoss("gilbert_elliott", pi, 0.0, pgb, pbg, disp, p_value, T, int(N), int(K))


def loss_sequence(run: RunLog, scatter: np.random.Generator | None = None) -> tuple[Array, int]:
    """A run's per-message loss sequence (``True``: lost), rebuilt from its per-second rows.

    Each second's ``lost`` messages form one run before its ``received`` ones (with
    ``scatter``: placed at random among them). The gaps counted in the first second with a
    delivery are left out: they are messages published before the subscriber matched (at
    10 % loss six runs lose 4-16 messages in their first second and none after), not losses
    of the running channel. Returns the sequence and the number of such start-up messages.
    """
    parts = []
    startup = 0
    started = False
    for rec, lst in zip(run.sub["received"].astype(int), run.sub["lost"].astype(int), strict=True):
        if not started:
            if rec == 0:
                continue  # nothing delivered yet: fate unknown
            started = True
            startup, lst = int(lst), 0
        block = np.concatenate([np.ones(lst, bool), np.zeros(rec, bool)])
        if scatter is not None:
            scatter.shuffle(block)
        parts.append(block)
    seq = np.concatenate(parts) if parts else np.zeros(0, bool)
    return seq, startup


# --------------------------------------------------------------------------- channel


@dataclass(frozen=True, eq=False)
class DerivedChannel:
    """A channel derived from per-second aggregates: loss, latency table (s), provenance."""

    loss: AggregateLoss
    loss_sequence: LossFit
    loss_scattered: LossFit
    levels: Array
    quantiles_s: Array
    received: int
    runs: int
    runs_without_data: int
    startup_lost: int = 0

    def channel(self) -> Any:
        """The :class:`~predsync.scenario.channels.Channel` to draw realizations from:
        ``latency_quantiles_s`` and the moments' loss model."""
        return _channel(self.loss.to_dict(), self.quantiles_s)

    def to_dict(self) -> dict[str, Any]:
        """``{messages, lost, loss, latency_s}`` like :mod:`fit`'s edge dicts."""
        q = self.quantiles_s

        def at(level: float) -> float:
            return float(np.interp(level, self.levels, q))

        return {
            "messages": self.loss.messages,
            "lost": self.loss.lost,
            "received": self.received,
            "runs": self.runs,
            "runs_without_data": self.runs_without_data,
            "startup_lost": self.startup_lost,
            "loss": self.loss.to_dict(),
            "loss_sequence": self.loss_sequence.to_dict(),
            "loss_scattered": self.loss_scattered.to_dict(),
            "latency_s": {
                "min": float(q[0]),
                "p50": at(0.5),
                "p90": at(0.9),
                "p99": at(0.99),
                "max": float(q[-1]),
                "levels": self.levels.tolist(),
                "quantiles": q.tolist(),
            },  # fmt: skip
        }


def derive_loss(runs: Sequence[RunLog]) -> tuple[AggregateLoss, LossFit, LossFit, int]:
    """The loss part of :func:`derive_channel` for runs that delivered something:
    ``(moments, sequence, scattered, startup_lost)``."""
    x = _rows(runs)
    run_of_row = np.concatenate([np.full(r.sub["received"].size, k) for k, r in enumerate(runs)])
    lost_rows = x["lost"].copy()
    off = 0
    for r in runs:  # the first second with a delivery: start-up, as in loss_sequence
        first = int(np.argmax(r.sub["received"] > 0))
        lost_rows[off + first] = 0
        off += r.sub["received"].size
    moments = gilbert_from_counts(x["received"] + lost_rows, lost_rows, groups=run_of_row)
    seqs = [loss_sequence(r) for r in runs]
    sequence = fit_loss_runs([s for s, _ in seqs])
    rng = np.random.default_rng(0)
    scattered = fit_loss_runs([loss_sequence(r, rng)[0] for r in runs])
    return moments, sequence, scattered, int(sum(k for _, k in seqs))


def derive_channel(
    runs: Sequence[RunLog], levels: Array = QUANTILE_LEVELS, shape: str = "maxent"
) -> DerivedChannel:
    """The per-message channel of a set of runs (one configuration): latency table from the
    per-second mixture, loss from the per-second counts (runs with no message received are
    left out)."""
    used = [r for r in runs if r.sub["received"].sum() > 0]
    if not used:
        raise TraceError("no run received any message")
    moments, sequence, scattered, startup = derive_loss(used)
    grid, F, received = latency_mixture_cdf(used, shape=shape)
    q_ms = quantile_table(grid, F, levels)
    return DerivedChannel(moments, sequence, scattered, np.asarray(levels, float), q_ms / 1e3,
                          received, len(used), len(runs) - len(used), startup)  # fmt: skip


def format_channels(
    channels: dict[int, DerivedChannel], dts: Sequence[float] = (0.01, 1 / 30)
) -> str:
    """The derived channels as a table: loss model and parameters, latency quantiles (ms),
    and the quantized delays (steps) at each ``dt``."""
    from predsync.scenario.timebase import latency_steps

    probes = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99, 1.0)

    def f(v: float | None, w: int = 8, d: int = 4) -> str:
        return f"{'-':>{w}}" if v is None or not math.isfinite(v) else f"{v:>{w}.{d}f}"

    lines = [
        "loss%  runs   msgs  lost  fit         model            rate      p      p_gb     "
        "p_bg   burst",
    ]
    for pct, ch in channels.items():
        for name, lo in (("moments", ch.loss.to_dict()), ("sequence", ch.loss_sequence.to_dict()),
                         ("scattered", ch.loss_scattered.to_dict())):  # fmt: skip
            lead = (f"{pct:>5} {ch.runs:>2}+{ch.runs_without_data:<2} {ch.loss.messages:>6} "
                    f"{ch.loss.lost:>5}") if name == "moments" else " " * 24  # fmt: skip
            lines.append(
                f"{lead}  {name:<10}  {lo['model']:<15} {f(lo['rate'])} {f(lo['p'], 6, 3)} "
                f"{f(lo['p_good_to_bad'])} {f(lo['p_bad_to_good'])} {f(lo['mean_burst'], 7, 2)}"
            )
    lines.append("")
    lines.append("latency quantiles (ms)")
    lines.append("loss%  " + " ".join(f"{'q' + format(100 * p, 'g'):>8}" for p in probes))
    for pct, ch in channels.items():
        vals = np.interp(probes, ch.levels, ch.quantiles_s) * 1e3
        lines.append(f"{pct:>5}  " + " ".join(f"{v:>8.3f}" for v in vals))
    for dt in dts:
        lines.append("")
        lines.append(f"delay (steps) at dt = {dt:.6g} s: ceil(L/dt), at least 1")
        lines.append("loss%  " + " ".join(f"{'q' + format(100 * p, 'g'):>8}" for p in probes))
        for pct, ch in channels.items():
            st = latency_steps(np.interp(probes, ch.levels, ch.quantiles_s), dt)
            lines.append(f"{pct:>5}  " + " ".join(f"{int(v):>8}" for v in st))
    return "\n".join(lines)


def _channel(loss: dict, quantiles_s: Any) -> Any:
    from predsync.scenario.channels import Burst, Channel

    q = tuple(float(x) for x in quantiles_s)
    if loss["model"] == "gilbert_elliott":
        return Channel(latency_quantiles_s=q,
                       burst=Burst(loss["p_good_to_bad"], loss["p_bad_to_good"]))  # fmt: skip
    return Channel(latency_quantiles_s=q, loss=float(loss["p"]) or None)


def derive_all(root: str | Path = DATA) -> dict[int, DerivedChannel]:
    """The derived channel of every emulated loss level (0, 10, 20, 30 %)."""
    runs = load_runs(root)
    return {
        pct: derive_channel([r for r in runs if r.loss_pct == pct])
        for pct in sorted({r.loss_pct for r in runs})
    }


def shipped_channels() -> dict[int, dict[str, Any]]:
    """The derived channels as shipped (``CHANNELS_JSON``), per loss level: the dicts of
    :meth:`DerivedChannel.to_dict`."""
    data = json.loads(CHANNELS_JSON.read_text())
    return {int(k.split("pct")[0]): v for k, v in data.items()}


def fitted_channel(loss_pct: int = 10) -> Any:
    """The shipped channel of one loss level as a
    :class:`~predsync.scenario.channels.Channel` (``latency_quantiles_s``, ``loss`` or
    ``burst``).

    Examples
    --------
    >>> ch = fitted_channel(20)
    >>> len(ch.latency_quantiles_s), ch.burst is not None
    (101, True)
    """
    got = shipped_channels()
    if loss_pct not in got:
        raise TraceError(
            f"{NAME}: loss level {loss_pct} %: expected one of "
            f"{', '.join(str(k) for k in sorted(got))}"
        )
    d = got[loss_pct]
    return _channel(d["loss"], d["latency_s"]["quantiles"])
