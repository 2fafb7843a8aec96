"""Per-edge channel fits from a per-message trace: a latency quantile table and a loss model
(docs/traces.md#fitting).

Latency
-------
The latencies (s) of the received messages, summarized by an empirical **quantile table**
at :data:`QUANTILE_LEVELS`: 101 points, ``0, 1, ..., 100 %`` (numpy's default ``linear``
quantile, so the 0 % point is the observed minimum and the 100 % point the observed
maximum), plus ``min, p50, p90, p99, max``.

Why 101 points: drawing by linear interpolation between the points (the channel key
``latency_quantiles_s``, :class:`predsync.scenario.latency.Latency`) gives a
distribution whose CDF equals the empirical CDF at every point and is monotone between
them, so the two CDFs differ by at most the level spacing, 0.01, anywhere -- a
Kolmogorov--Smirnov distance of at most 0.01 by construction, well inside the 0.05 the tests
ask for; after quantization to steps (a coarser grid) the distance can only shrink. The table
keeps the observed maximum exactly, so draws never exceed the worst latency seen (what a
design bound ``tau_bar`` must cover), and it is small enough for a scenario file (101
numbers per edge). The price is the tail above p99: it is one linear segment from p99 to the
maximum. Pass finer ``levels`` (any increasing grid from 0 to 1) where the tail matters.

Loss
----
The loss sequence of an edge (message order = send order) is fitted by two models, and the
better by **BIC** is chosen:

* **Bernoulli** (1 parameter): each message lost with probability ``p``, independently;
  ``p = lost / messages``. predsync: ``loss = p``.
* **Gilbert--Elliott** as predsync's ``Burst`` (2 parameters) with ``loss = 0``: a two-state
  Markov chain stepped once per message, **the bad state always loses and the good state
  never does** (:func:`predsync.simulation.realization.realize`: ``lost[s] = bad``; then bad
  with probability
  ``p_good_to_bad`` after a good message, good again with ``p_bad_to_good``). The state is
  then observed -- lost = bad -- so the likelihood is that of a Markov chain on
  lost/received, and the MLE is closed form from the transition counts:
  ``p_good_to_bad = n(recv -> lost) / n(recv -> *)``,
  ``p_bad_to_good = n(lost -> recv) / n(lost -> *)``; the mean burst length is
  ``1 / p_bad_to_good``. (A good-state loss ``loss > 0`` together with a burst makes the state
  hidden; that 3-parameter model would need EM and is not fitted here.)

Both log-likelihoods are of the same data, messages ``2..n`` given the first (predsync's chain
starts good, which cannot explain a trace whose first message is lost; conditioning on the
first message sidesteps it): ``BIC = k ln(n - 1) - 2 ln L`` with ``k = 1`` and ``2``; the
smaller wins, a tie goes to Bernoulli. A chain with no good-to-bad transition (no loss) or no
bad-state transition (only the last message lost) is not a valid ``Burst`` (probabilities in
``(0, 1]``): Gilbert--Elliott is then reported but not eligible.

Examples
--------
>>> lost = np.array([0, 0, 1, 1, 1, 0, 0, 0, 1, 1, 0, 0] * 50, dtype=bool)
>>> f = fit_loss(lost)
>>> f.model, round(f.gilbert.p_good_to_bad, 3), round(f.gilbert.p_bad_to_good, 3)
('gilbert_elliott', 0.287, 0.4)
>>> round(f.bernoulli.p, 3)
0.417
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from predsync.core.errors import PredsyncError
from predsync.scenario.trace import EdgeTrace, Trace

__all__ = [
    "QUANTILE_LEVELS",
    "LatencyFit",
    "BernoulliFit",
    "GilbertFit",
    "LossFit",
    "EdgeFit",
    "fit_latency",
    "fit_bernoulli",
    "fit_gilbert",
    "fit_loss",
    "fit_loss_runs",
    "fit_edge",
    "fit_trace",
    "format_table",
    "format_rows",
    "fits_toml",
    "gilbert_chain",
    "synthetic_edge",
    "synthetic_trace",
    "lognormal",
]

Array = np.ndarray
#: the quantile table's levels: 0, 1, ..., 100 %
QUANTILE_LEVELS: Array = np.linspace(0.0, 1.0, 101)


def _xlogy(x: float, y: float) -> float:
    return 0.0 if x == 0 else x * math.log(y)


def _opt(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


@dataclass(frozen=True)
class LatencyFit:
    """A latency quantile table (s) and its summary.

    Attributes
    ----------
    levels, quantiles : (m,) float64 arrays
        Probabilities and latency quantiles (s).
    min, p50, p90, p99, max : float
    received : int
        Messages the table is fitted from.
    """

    levels: Array
    quantiles: Array
    min: float
    p50: float
    p90: float
    p99: float
    max: float
    received: int

    def to_dict(self, table: bool = True) -> dict[str, Any]:
        """``{min, p50, p90, p99, max}`` and, with ``table``, ``levels`` and ``quantiles``."""
        out: dict[str, Any] = {k: getattr(self, k) for k in ("min", "p50", "p90", "p99", "max")}
        if table:
            out["levels"] = self.levels.tolist()
            out["quantiles"] = self.quantiles.tolist()
        return out


@dataclass(frozen=True)
class BernoulliFit:
    """Bernoulli loss: ``p`` (all messages), and the conditional ``loglik`` and ``bic``."""

    p: float
    loglik: float
    bic: float


@dataclass(frozen=True)
class GilbertFit:
    """predsync's Gilbert--Elliott chain (bad always loses, good never): MLE and score.

    ``p_bad_to_good`` is ``None`` with no bad-state transition, ``p_good_to_bad`` with no
    good-state one; ``eligible`` says whether both lie in ``(0, 1]`` (a valid ``Burst``).
    """

    p_good_to_bad: float | None
    p_bad_to_good: float | None
    loglik: float
    bic: float
    counts: tuple[int, int, int, int]  # n_gg, n_gb, n_bg, n_bb

    @property
    def eligible(self) -> bool:
        """Both probabilities in ``(0, 1]``."""
        a, b = self.p_good_to_bad, self.p_bad_to_good
        return a is not None and b is not None and 0 < a <= 1 and 0 < b <= 1

    @property
    def mean_burst(self) -> float | None:
        """Mean length of a run of losses, ``1 / p_bad_to_good``."""
        return None if not self.p_bad_to_good else 1.0 / self.p_bad_to_good

    @property
    def loss_rate(self) -> float | None:
        """The chain's stationary loss rate ``p_gb / (p_gb + p_bg)``."""
        a, b = self.p_good_to_bad, self.p_bad_to_good
        if a is None or b is None or a + b == 0:
            return None
        return a / (a + b)


@dataclass(frozen=True)
class LossFit:
    """Both loss models and the choice by BIC (``model``: ``bernoulli`` or
    ``gilbert_elliott``)."""

    model: str
    messages: int
    lost: int
    bernoulli: BernoulliFit
    gilbert: GilbertFit

    def to_dict(self) -> dict[str, Any]:
        """``{model, p, p_good_to_bad, p_bad_to_good, mean_burst, rate, bic, models}``.

        ``p`` is predsync's ``loss`` key of the chosen model (Gilbert--Elliott: 0, its bad
        state carries every loss); ``rate`` the fraction of messages lost; ``mean_burst`` the
        chosen model's mean run of losses (Bernoulli: ``1 / (1 - p)``).
        """
        b, g = self.bernoulli, self.gilbert
        ge = self.model == "gilbert_elliott"
        out: dict[str, Any] = {
            "model": self.model,
            "p": 0.0 if ge else b.p,
            "p_good_to_bad": _opt(g.p_good_to_bad) if ge else None,
            "p_bad_to_good": _opt(g.p_bad_to_good) if ge else None,
            "mean_burst": _opt(g.mean_burst)
            if ge
            else (_opt(1 / (1 - b.p)) if 0 < b.p < 1 else None),
            "rate": self.lost / self.messages if self.messages else None,
            "bic": {"bernoulli": _opt(b.bic), "gilbert_elliott": _opt(g.bic)},
            "models": {
                "bernoulli": {"p": b.p, "loglik": _opt(b.loglik), "bic": _opt(b.bic)},
                "gilbert_elliott": {
                    "p_good_to_bad": _opt(g.p_good_to_bad),
                    "p_bad_to_good": _opt(g.p_bad_to_good),
                    "mean_burst": _opt(g.mean_burst),
                    "loss_rate": _opt(g.loss_rate),
                    "loglik": _opt(g.loglik),
                    "bic": _opt(g.bic),
                    "eligible": g.eligible,
                },
            },
        }
        return out


@dataclass(frozen=True)
class EdgeFit:
    """The fit of one edge."""

    edge: tuple[Any, Any]
    messages: int
    lost: int
    loss: LossFit
    latency: LatencyFit | None

    def channel(self) -> Any:
        """The fitted :class:`~predsync.scenario.channels.Channel`: ``latency_quantiles_s``
        (the table), and ``loss`` (Bernoulli) or ``burst`` (Gilbert--Elliott), the chosen
        model; an edge that delivered nothing has no latency table."""
        from predsync.scenario.channels import Burst, Channel

        lat = None if self.latency is None else tuple(float(x) for x in self.latency.quantiles)
        d = self.loss.to_dict()
        if d["model"] == "gilbert_elliott":
            return Channel(latency_quantiles_s=lat,
                           burst=Burst(d["p_good_to_bad"], d["p_bad_to_good"]))  # fmt: skip
        return Channel(latency_quantiles_s=lat, loss=d["p"] or None)

    def to_dict(self, table: bool = True) -> dict[str, Any]:
        """``{from, to, messages, lost, loss: {...}, latency_s: {...}}`` (JSON-ready)."""
        return {
            "from": self.edge[0],
            "to": self.edge[1],
            "messages": self.messages,
            "lost": self.lost,
            "loss": self.loss.to_dict(),
            "latency_s": None if self.latency is None else self.latency.to_dict(table),
        }


# --------------------------------------------------------------------------- fits


def fit_latency(latency_s: Array, levels: Array | None = None) -> LatencyFit | None:
    """The quantile table of the finite latencies (``nan``: lost, ignored).

    Parameters
    ----------
    latency_s : array of float
    levels : array of float, optional
        Increasing probabilities from 0 to 1 (default :data:`QUANTILE_LEVELS`).

    Returns
    -------
    LatencyFit or None
        ``None`` when no message was received.
    """
    lv = QUANTILE_LEVELS if levels is None else np.asarray(levels, dtype=np.float64)
    if lv.ndim != 1 or lv[0] != 0 or lv[-1] != 1 or (np.diff(lv) <= 0).any():
        raise PredsyncError("levels: expected increasing probabilities from 0 to 1")
    x = np.asarray(latency_s, dtype=np.float64)
    x = x[~np.isnan(x)]
    if x.size == 0:
        return None
    probe = np.array([0.5, 0.9, 0.99])
    q = np.quantile(x, np.concatenate([lv, probe]))
    qt = np.maximum.accumulate(q[: lv.size])  # guard against rounding non-monotonicity
    return LatencyFit(
        lv.copy(),
        qt,
        float(qt[0]),
        float(q[-3]),
        float(q[-2]),
        float(q[-1]),
        float(qt[-1]),
        int(x.size),
    )


def _bernoulli_fit(k: int, n: int, k_cond: int, m: int) -> BernoulliFit:
    """``p = k / n`` over ``n`` messages; ``loglik`` of the ``m`` messages after the first
    (``k_cond`` of them lost) at their own MLE, and its BIC."""
    p_cond = k_cond / m if m else 0.0
    ll = _xlogy(k_cond, p_cond) + _xlogy(m - k_cond, 1 - p_cond)
    return BernoulliFit(k / n if n else 0.0, ll, 1 * math.log(m) - 2 * ll if m else math.inf)


def fit_bernoulli(lost: Array) -> BernoulliFit:
    """Bernoulli MLE ``p = lost / n``; ``loglik`` of messages ``2..n`` at their own MLE."""
    x = np.asarray(lost, dtype=bool)
    return _bernoulli_fit(int(x.sum()), x.size, int(x[1:].sum()), max(x.size - 1, 0))


def _transitions(x: Array) -> tuple[int, int, int, int]:
    """``(n_gg, n_gb, n_bg, n_bb)``: the chain's transitions in one loss sequence."""
    if x.size < 2:
        return (0, 0, 0, 0)
    a, b = x[:-1], x[1:]
    n_gb = int(np.count_nonzero(~a & b))
    n_bg = int(np.count_nonzero(a & ~b))
    n_bb = int(np.count_nonzero(a & b))
    return (int(a.size - n_gb - n_bg - n_bb), n_gb, n_bg, n_bb)


def _gilbert_fit(counts: Sequence[int], m: int) -> GilbertFit:
    """The chain's closed-form MLE and ``loglik`` from its transition counts, and the BIC
    over ``m`` transitions."""
    n_gg, n_gb, n_bg, n_bb = (int(c) for c in counts)
    pgb = n_gb / (n_gg + n_gb) if n_gg + n_gb else None
    pbg = n_bg / (n_bg + n_bb) if n_bg + n_bb else None
    ll = 0.0
    if pgb is not None:
        ll += _xlogy(n_gb, pgb) + _xlogy(n_gg, 1 - pgb)
    if pbg is not None:
        ll += _xlogy(n_bg, pbg) + _xlogy(n_bb, 1 - pbg)
    bic = 2 * math.log(m) - 2 * ll if m else math.inf
    return GilbertFit(pgb, pbg, ll, bic, (n_gg, n_gb, n_bg, n_bb))


def fit_gilbert(lost: Array) -> GilbertFit:
    """predsync's Gilbert--Elliott chain (bad = lost): closed-form MLE from the transition
    counts, ``loglik`` of messages ``2..n`` given the first."""
    x = np.asarray(lost, dtype=bool)
    return _gilbert_fit(_transitions(x), max(x.size - 1, 0))


def _chosen(b: BernoulliFit, g: GilbertFit) -> str:
    """The model of the smaller BIC (ties and an ineligible chain: Bernoulli)."""
    return "gilbert_elliott" if g.eligible and g.bic < b.bic else "bernoulli"


def fit_loss(lost: Array) -> LossFit:
    """Both loss models, the smaller BIC chosen (ties and an ineligible chain: Bernoulli)."""
    x = np.asarray(lost, dtype=bool)
    b, g = fit_bernoulli(x), fit_gilbert(x)
    return LossFit(_chosen(b, g), int(x.size), int(x.sum()), b, g)


def fit_loss_runs(runs: Sequence[Array]) -> LossFit:
    """:func:`fit_loss` over several independent loss sequences (runs) of one channel.

    The likelihoods are products over the runs, each conditioned on its own first message:
    Bernoulli ``p`` is the pooled fraction, the chain's MLE comes from the transition counts
    summed over the runs (no transition between the end of one run and the start of the
    next), and ``BIC = k ln(sum (n_r - 1)) - 2 ln L``.
    """
    seqs = [np.asarray(r, dtype=bool) for r in runs if np.size(r) > 0]
    n = sum(s.size for s in seqs)
    k = sum(int(s.sum()) for s in seqs)
    m = sum(s.size - 1 for s in seqs)
    b = _bernoulli_fit(k, n, sum(int(s[1:].sum()) for s in seqs), m)
    counts = np.zeros(4, dtype=np.int64)
    for s in seqs:
        counts += np.array(_transitions(s))
    g = _gilbert_fit(counts.tolist(), m)
    return LossFit(_chosen(b, g), n, k, b, g)


def fit_edge(edge: tuple[Any, Any], et: EdgeTrace, levels: Array | None = None) -> EdgeFit:
    """The fit of one edge's trace (loss sequence in send order, latencies of the delivered
    messages)."""
    lost = et.lost
    return EdgeFit(edge, len(et), int(lost.sum()), fit_loss(lost), fit_latency(et.latency, levels))


def fit_trace(trace: Trace, levels: Array | None = None) -> dict[tuple[Any, Any], EdgeFit]:
    """One :class:`EdgeFit` per edge of ``trace``, in its order."""
    return {e: fit_edge(e, et, levels) for e, et in trace.edges.items()}


def format_rows(rows: Sequence[Mapping[str, Any]], dt: float | None = None) -> str:
    """The per-edge table ``predsync trace fit`` prints, of fit dicts
    (:meth:`EdgeFit.to_dict` with ``table=False``): messages, loss model and parameters,
    latency summary (ms) and, with ``dt``, the p50/p99/max delays in steps (the physical rule,
    :func:`predsync.scenario.timebase.latency_steps`)."""
    from predsync.scenario.timebase import latency_steps

    head = (
        f"  {'edge':<12} {'msgs':>8} {'lost':>6}  {'loss model':<15} {'p':>7} {'p_gb':>7} "
        f"{'p_bg':>7} {'burst':>6}  {'min':>8} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>8}"
    )
    if dt is not None:
        head += f"  {'steps p50/p99/max':>17}"
    lines = [head + "   (latency ms)"]

    def f(x: float | None, w: int = 7, d: int = 4) -> str:
        return f"{'-':>{w}}" if x is None else f"{x:>{w}.{d}f}"

    for r in rows:
        lo = r["loss"]
        lat = r["latency_s"]
        edge = f"{r['from']}->{r['to']}"
        row = (
            f"  {edge:<12} {r['messages']:>8} {r['lost']:>6}  {lo['model']:<15} {f(lo['p'])} "
            f"{f(lo['p_good_to_bad'])} {f(lo['p_bad_to_good'])} {f(lo['mean_burst'], 6, 2)}"
        )
        if lat is None:
            row += "  " + " ".join(f"{'-':>8}" for _ in range(5))
        else:
            row += "  " + " ".join(
                f"{1e3 * lat[k]:>8.3f}" for k in ("min", "p50", "p90", "p99", "max")
            )
            if dt is not None:
                st = latency_steps([lat["p50"], lat["p99"], lat["max"]], dt)
                row += f"  {'/'.join(str(int(x)) for x in st):>17}"
        lines.append(row)
    return "\n".join(lines)


def format_table(fits: Sequence[EdgeFit], dt: float | None = None) -> str:
    """:func:`format_rows` of the fits."""
    return format_rows([ef.to_dict(table=False) for ef in fits], dt)


def fits_toml(
    fits: Sequence[EdgeFit],
    dt: float | None = None,
    source: str = "",
    delays: Mapping | None = None,
) -> str:
    """The fitted channels as ``[[edges]]`` tables to paste into a scenario (or read with
    :func:`predsync.scenario.files.loads_scenario` after the scenario's other tables).

    Each table has ``from``, ``to``, the delay -- ``delays[(from, to)]`` if given, else with
    ``dt`` the steps of the fastest delivery (``delay = latency_steps(min, dt)``), else the
    fastest delivery in seconds (``delay_s``) -- and the channel keys of
    :meth:`EdgeFit.channel`, with the fit's summary as comments.
    """
    from predsync.scenario.channels import channel_to_toml
    from predsync.scenario.timebase import latency_steps

    out = [
        "# channels fitted by predsync trace fit (docs/traces.md#fitting)"
        + (f" from {source}" if source else ""),
        f"# latency: the {QUANTILE_LEVELS.size}-point quantile table (levels 0, 1, ..., 100 %), "
        "seconds; loss: Bernoulli or Gilbert-Elliott, the smaller BIC",
    ]
    for ef in fits:
        j, i = ef.edge
        d = ef.loss.to_dict()
        out += ["", "[[edges]]"]
        lat = ef.latency
        if lat is not None:
            out.append(
                f"# {ef.messages} messages, {ef.lost} lost; latency min {lat.min * 1e3:.4g} ms, "
                f"p50 {lat.p50 * 1e3:.4g}, p90 {lat.p90 * 1e3:.4g}, p99 {lat.p99 * 1e3:.4g}, "
                f"max {lat.max * 1e3:.4g} ms"
            )
        out.append(f"# loss model {d['model']} (BIC bernoulli {d['bic']['bernoulli']}, "
                   f"gilbert_elliott {d['bic']['gilbert_elliott']})")  # fmt: skip
        out.append(f"from = {j if isinstance(j, int) else repr(str(j))}")
        out.append(f"to = {i if isinstance(i, int) else repr(str(i))}")
        if delays is not None and (j, i) in delays:
            out.append(f"delay = {int(delays[(j, i)])}")
        elif dt is not None and lat is not None:
            out.append(f"delay = {int(latency_steps([lat.min], dt)[0])}  # the fastest delivery")
        elif lat is not None:
            out.append(f"delay_s = {lat.min!r}  # the fastest delivery")
        out += channel_to_toml(ef.channel())
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- synthetic traces


def gilbert_chain(u: Array, p_good_to_bad: float, p_bad_to_good: float) -> Array:
    """Whether each message finds predsync's Gilbert--Elliott chain in its bad state.

    The loop of :func:`predsync.simulation.realization.realize`, vectorized: ``bad`` starts
    ``False``; for ``s = 0..n-1``: ``lost[s] = bad``; ``bad = u[s] >= p_bad_to_good if bad
    else u[s] < p_good_to_bad``. Each step's map is a constant (both branches agree), the
    identity or the negation, so the state after step ``s`` is the value of the last constant
    map at or before ``s`` flipped by the parity of the negations since.

    Examples
    --------
    >>> gilbert_chain(np.array([0.01, 0.5, 0.9, 0.2, 0.0]), 0.05, 0.3).tolist()
    [False, True, True, True, False]
    """
    u = np.asarray(u, dtype=np.float64)
    n = u.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    if_good = u < p_good_to_bad  # next state from good
    if_bad = u >= p_bad_to_good  # next state from bad
    const = if_good == if_bad
    neg = (if_good & ~if_bad).astype(np.int64)
    cneg = np.cumsum(neg)
    idx = np.arange(n)
    last = np.maximum.accumulate(np.where(const, idx, -1))
    base = np.where(last >= 0, if_good[np.maximum(last, 0)], False)
    flips = cneg - np.where(last >= 0, cneg[np.maximum(last, 0)], 0)
    after = base ^ (flips % 2 == 1)  # state after step s
    lost = np.empty(n, dtype=bool)
    lost[0] = False
    lost[1:] = after[:-1]
    return lost


Sampler = Callable[[np.random.Generator, int], Array]


def lognormal(median_s: float, sigma: float, offset_s: float = 0.0) -> Sampler:
    """A sampler of ``offset + LogNormal(ln median, sigma)`` latencies (s)."""

    def draw(rng: np.random.Generator, n: int) -> Array:
        return offset_s + rng.lognormal(np.log(median_s), sigma, n)

    return draw


def synthetic_edge(
    n: int,
    rng: np.random.Generator,
    *,
    period: float = 0.01,
    start: float = 0.0,
    latency: Sampler | None = None,
    loss: float = 0.0,
    burst: tuple[float, float] | None = None,
) -> EdgeTrace:
    """One edge's trace of ``n`` messages with known parameters (tests, benchmark): sent
    every ``period`` s from ``start``, latencies from ``latency`` (default lognormal, median
    5 ms, sigma 0.5), lost by Bernoulli ``loss`` and/or the Gilbert--Elliott ``burst``
    ``(p_good_to_bad, p_bad_to_good)`` (bad always loses, starts good).

    Examples
    --------
    >>> e = synthetic_edge(3, np.random.default_rng(0), latency=lambda r, n: np.full(n, 0.003))
    >>> e.send_time.tolist(), e.latency.round(12).tolist()
    ([0.0, 0.01, 0.02], [0.003, 0.003, 0.003])
    """
    lat = (latency or lognormal(0.005, 0.5))(rng, n)
    send = start + np.arange(n) * period
    lost = np.zeros(n, dtype=bool)
    if loss:
        lost |= rng.random(n) < loss
    if burst is not None:
        lost |= gilbert_chain(rng.random(n), *burst)
    return EdgeTrace(send, np.where(lost, np.nan, send + lat))


def synthetic_trace(
    spec: Mapping[tuple[Any, Any], Mapping[str, Any]], n: int, seed: int = 0
) -> Trace:
    """A :class:`~predsync.scenario.trace.Trace` with ``n`` messages per edge;
    ``spec[edge]`` holds the keyword arguments of :func:`synthetic_edge` for that edge."""
    rng = np.random.default_rng(seed)
    return Trace({e: synthetic_edge(n, rng, **kw) for e, kw in spec.items()}, "synthetic")
