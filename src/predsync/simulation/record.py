"""What the network did in one run and what every receiver used: :class:`NetworkRecord`
(and, with ``horizons = "adaptive"``, :class:`AdaptiveRecord`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from predsync.core.validation import plural
from predsync.scenario.channels import EdgeChannel
from predsync.simulation.realization import Realization

if TYPE_CHECKING:
    from predsync.simulation.alignment import ClockTracks

Array = np.ndarray

__all__ = ["AdaptiveRecord", "NetworkRecord"]


@dataclass(eq=False)
class AdaptiveRecord:
    """What ``horizons = "adaptive"`` did in one run (docs/networks.md#horizons-re-planned-online).

    Attributes
    ----------
    raises : dict ``{(j, i): [(k, BoundChange), ...]}``
        The bounds receivers raised, at the true step ``k``.
    widened : dict ``{(j, i): [(k, BoundChange), ...]}``
        The windows senders widened on a request, at the true step ``k``.
    reading_true : dict ``{(j, i): (K+1,) bool array}``
        Whether every entry the receiver read on the edge at ``k`` was the true value
        ``xi_j(k + m)`` (``v(k + m)`` from the exosystem; ``False`` before the first
        message).
    requests : list of ``(k, receiver, sender, bound, window)``
        Every window request, at the true step it was sent.
    """

    raises: dict[tuple[int, int], list]
    widened: dict[tuple[int, int], list]
    reading_true: dict[tuple[int, int], Array]
    requests: list[tuple[int, int, int, int, int]] = field(default_factory=list)

    def changed(self) -> list[tuple[int, int]]:
        """The edges whose bound or window changed, in order."""
        return sorted(set(self.raises) | set(self.widened))

    def first_change(self, edge: tuple[int, int]) -> int | None:
        """The first step the edge's bound or window changed at (``None``: never)."""
        ks = [k for k, _ in self.raises.get(edge, [])] + [k for k, _ in self.widened.get(edge, [])]
        return min(ks) if ks else None

    def requests_done(self, delays: dict[tuple[int, int], int]) -> int | None:
        """``t_R``: the step the last window request reached its sender (``None``: none)."""
        if not self.requests:
            return None
        return max(k + max(1, delays[(j, i)]) for k, i, j, _, _ in self.requests)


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
    drifts : (N+1,) array or None
        Clock drifts (ppm).
    clock : ClockTracks or None
        Every node's counter and corrected index (``clock = "estimate"`` or drift).
    sent : (K+1, E) int64 array or None
        The true send step of the message each receiver used (``-1``: none), when clocks
        are not the true step plus a constant.
    adaptive : AdaptiveRecord or None
        What ``horizons = "adaptive"`` did.
    """

    receive: str
    send: str
    realization: Realization
    age: Array | None
    fill: Array | Callable[[], Array] | None
    channels: tuple[EdgeChannel, ...]
    offsets: Array
    drifts: Array | None = None
    clock: ClockTracks | None = None
    sent: Array | None = None
    adaptive: AdaptiveRecord | None = None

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

    def true_ages(self) -> Array:
        """The true age (steps since sending) of the message each receiver used (``-1``:
        none): :attr:`sent` where the clocks move, else the ages read minus the clock bias
        (the ages read with offsets ``0``)."""
        if self.sent is not None:
            k = np.arange(self.sent.shape[0])[:, None]
            return np.where(self.sent >= 0, k - self.sent, -1)
        ages = self.ages()
        if not self.offsets.any() or self.receive == "nominal":
            return ages
        src = np.array([j for j, _ in self.realization.edges])
        dst = np.array([i for _, i in self.realization.edges])
        b = self.offsets[dst] - self.offsets[src]
        return np.where(ages >= 0, ages - b, -1)

    def _judged(self) -> tuple[Array, Array]:
        """The ages the claim is judged on and the first step judged, per edge: the ages
        read (the true ones where trusted counters are biased, a reason of its own), from
        ``k = tau_bar`` on; with ``clock = "estimate"`` the true ages, from
        ``max(tau_bar, T'_i)`` on (the steps the proof reads, once the counters are
        aligned: docs/networks.md#aligned-step-counters)."""
        tb = np.array([ch.bound for ch in self.channels])
        if not self.estimating:  # biased counters: judge the true ages (the bias is a reason)
            biased = self.offsets.any() or self.drifting
            return (self.true_ages() if biased else self.ages()), tb
        T = self.claim_T()
        start = np.array(
            [max(int(b), T.get(i, 0)) for b, (_, i) in zip(tb, self.realization.edges, strict=True)]
        )
        return self.true_ages(), start

    def outside_bound(self) -> Array:
        """Per edge: steps ``k >= tau_bar`` at which the message used was not between
        ``tau`` and ``tau_bar`` old (or there was none): where the claim of
        docs/networks.md#exactness-under-bounded-jitter does not apply
        (:meth:`older_steps`, :meth:`younger_steps`, :meth:`missing_steps`)."""
        return self.older_steps() + self.younger_steps() + self.missing_steps()

    def _counts(self, which: str) -> Array:
        if self.age is None and self.sent is None:
            return np.zeros(len(self.channels), dtype=np.int64)
        ages, start = self._judged()
        tau = self._tau()
        tb = np.array([ch.bound for ch in self.channels])
        k = np.arange(ages.shape[0])[:, None]
        due = k >= start
        if which == "older":
            bad = due & (ages > tb)
        elif which == "younger":
            bad = due & (ages >= 0) & (ages < tau)
        else:
            bad = due & (ages < 0)
        return bad.sum(axis=0)

    def older_steps(self) -> Array:
        """Per edge: steps ``k >= tau_bar`` whose message was older than ``tau_bar``."""
        return self._counts("older")

    def younger_steps(self) -> Array:
        """Per edge: steps ``k >= tau_bar`` whose message was read younger than ``tau``
        (only biased ages: clock offsets)."""
        return self._counts("younger")

    def missing_steps(self) -> Array:
        """Per edge: steps ``k >= tau_bar`` at which no message had been used yet (none had
        arrived): not an old message, a missing one."""
        return self._counts("missing")

    @property
    def estimating(self) -> bool:
        """``clock = "estimate"``: the agents aligned their counters from the traffic."""
        return self.clock is not None and self.clock.clock == "estimate"

    @property
    def drifting(self) -> bool:
        """Some agent's clock drifts."""
        return self.drifts is not None and bool(np.asarray(self.drifts).any())

    def ideal(self) -> bool:
        """The paper's network: every message ``tau`` late, ``tau_bar = tau``, no offsets
        or drift, counters trusted."""
        return (
            self.realization.ideal
            and not self.offsets.any()
            and not self.drifting
            and not self.estimating
            and self.adaptive is None
            and all(ch.bound == ch.delay for ch in self.channels)
        )

    def clock_exact_from(self) -> Array | None:
        """Per node ``0..N``: the first step from which its corrected index is the true
        step to the end of the run (``-1``: not at the end); ``None`` without clock tracks."""
        return None if self.clock is None else self.clock.exact_from()

    def aligned(self) -> bool:
        """The counters the receivers read ages on are the exosystem's by the end of the
        run: trusted without offset or drift, or every estimate exact at the end."""
        if self.estimating:
            ex = self.clock_exact_from()
            return ex is not None and bool((ex >= 0).all())
        return not self.offsets.any() and not self.drifting

    def claim_T(self) -> dict[int, int]:
        """The exactness time the claim gives every agent: ``T_i(tau_bar)`` (Lemma 1 under
        the bounds), and with ``clock = "estimate"`` ``T'_i = max(E_i, max_j (T'_j +
        tau_bar_{j,i}))``, ``E_i`` the step from which agent ``i``'s counter is aligned to
        the end of the run (``T'_0 = 0``; docs/networks.md#aligned-step-counters)."""
        bounds = {e: ch.bound for e, ch in zip(self.realization.edges, self.channels, strict=True)}
        ex = self.clock_exact_from() if self.estimating else None
        preds: dict[int, list[tuple[int, int]]] = {}
        for (j, i), tb in bounds.items():
            preds.setdefault(i, []).append((j, tb))
        out: dict[int, int] = {0: 0}
        for i in _topological(bounds):
            if i == 0:
                continue
            t = max((out[j] + tb for j, tb in preds.get(i, []) if j in out), default=0)
            if ex is not None and ex[i] >= 0:
                t = max(t, int(ex[i]))
            out[i] = t
        return out

    def suggested_bounds(self) -> dict[tuple[int, int], tuple[int, int]]:
        """Per edge outside its bound: ``(largest age, bound)`` -- the bound that would have
        covered this run (:func:`predsync.simulation.selection.learned_bounds`, on the true
        ages); empty where no bound helps (``nominal`` reads no stamps; trusted counters
        with offsets or drift bias every age)."""
        return {e: (a, b) for e, (a, b, _) in self._suggestions().items()}

    def _suggestions(self) -> dict[tuple[int, int], tuple[int, int, str]]:
        if self.receive == "nominal" or (not self.estimating and not self.aligned()):
            return {}
        if self.realization.ideal and all(ch.bound >= ch.delay for ch in self.channels):
            return {}
        from predsync.simulation.selection import bound_suggestions

        return bound_suggestions(self.realization, self.channels)

    def suggestion_lines(self) -> list[str]:
        """:meth:`suggested_bounds` as sentences: ``"1->4: ages up to 9 > tau_bar 6; bound = 9
        (margin = 3) would have covered this run"``."""
        return [text for _, _, text in self._suggestions().values()]

    def exact_again_from(self, edge: tuple[int, int]) -> int | None:
        """``horizons = "adaptive"``: the first step from which the readings on ``edge`` are
        complete (no fill) and true to the end of the run, after its first change of bound
        or window (``None``: not by the end, or no change)."""
        ad = self.adaptive
        if ad is None:
            return None
        first = ad.first_change(edge)
        if first is None:
            return None
        n = self.realization.edges.index(edge)
        fill = self.fills()[:, n]
        ok = ~fill
        true = ad.reading_true.get(edge)
        if true is not None:
            ok = ok & true
        if not ok[-1]:
            return None
        bad = np.nonzero(~ok)[0]
        return int(max(first, int(bad[-1]) + 1 if bad.size else 0))

    def adaptive_summary(self) -> dict[str, Any] | None:
        """What ``horizons = "adaptive"`` did, as JSON-able data (``None``: fixed): per edge
        whose bound or window changed, the raises and widenings, ``exact_again_from`` and
        the claim's bound ``t_R + T'_i`` (``t_R`` the step the last window request reached
        its sender, ``T'`` Lemma 1's ``T`` under the raised bounds;
        docs/networks.md#horizons-re-planned-online)."""
        ad = self.adaptive
        if ad is None:
            return None
        edges = self.realization.edges
        delays = {e: ch.delay for e, ch in zip(edges, self.channels, strict=True)}
        bounds = {e: ch.bound for e, ch in zip(edges, self.channels, strict=True)}
        for e, raised in ad.raises.items():
            bounds[e] = max(bounds[e], raised[-1][1].new_bound)
        t_R = ad.requests_done(delays)
        T_new = _longest(bounds)
        changes: dict[str, Any] = {}
        for edge in ad.changed():
            changes[_edge_label(edge)] = {
                "raised": [
                    {"k": k, "bound": [c.old_bound, c.new_bound], "ages": list(c.ages)}
                    for k, c in ad.raises.get(edge, [])
                ],
                "widened": [
                    {
                        "k": k,
                        "bound": [c.old_bound, c.new_bound],
                        "window": [c.old_window, c.new_window],
                    }
                    for k, c in ad.widened.get(edge, [])
                ],
                "exact_again_from": self.exact_again_from(edge),
                "exact_again_by": None if t_R is None else t_R + T_new[edge[1]],
                "fills_stop_by": None if t_R is None else t_R + bounds[edge],
            }
        return {
            "mode": "adaptive",
            "changes": changes,
            "requests_done": t_R,
            "bounds": {_edge_label(e): b for e, b in bounds.items() if b != delays[e]},
            "T_new": {str(i): t for i, t in T_new.items() if i},
        }

    def clock_summary(self) -> dict[str, Any] | None:
        """The counters (``clock = "estimate"`` or drift) as JSON-able data: per agent the
        offset in use at the end, the step from which the counter is aligned, and every
        re-alignment (``None`` without clock tracks)."""
        tr = self.clock
        if tr is None:
            return None
        N = tr.index.shape[0] - 1
        ex = tr.exact_from()
        K = tr.index.shape[1] - 1
        final = tr.counter[:, K] - tr.index[:, K]
        out: dict[str, Any] = {
            "mode": tr.clock,
            "offset": {
                str(i): int(final[i]) if tr.informed[i, K] else None for i in range(1, N + 1)
            },
            "aligned_from": {str(i): (int(ex[i]) if ex[i] >= 0 else None) for i in range(1, N + 1)},
            "realignments": [
                {"agent": i, "k": k, "old": ev.old, "new": ev.new, "kind": ev.kind}
                for i in sorted(tr.events)
                for k, ev in tr.events[i]
                if ev.kind != "align"
            ],
        }
        if self.drifting:
            assert self.drifts is not None
            out["drift_ppm"] = {
                str(i): float(self.drifts[i]) for i in range(1, N + 1) if self.drifts[i]
            }
        if self.estimating:
            out["claim_T"] = {str(i): t for i, t in self.claim_T().items() if i}
        return out

    def within_bound(self) -> bool:
        """Whether the claim's hypothesis held on every edge: ``freshest`` or ``playout``
        (or the ideal network, where ``nominal`` is the same), counters aligned (no clock
        offset or drift; with ``clock = "estimate"`` every estimate exact at the end), and
        every age in ``tau..tau_bar`` from ``k = tau_bar`` on (the true ages with
        ``clock = "estimate"``)."""
        if self.ideal():
            return True
        return (
            self.receive in ("freshest", "playout")
            and self.aligned()
            and not self.outside_bound().any()
        )

    def why_not(self) -> list[str]:
        """Why the claim does not apply (empty when :meth:`within_bound`), one clause per
        reason: a missing message is called missing, never old."""
        if self.within_bound():
            return []
        out = []
        edges = self.realization.edges
        if self.receive == "nominal":
            text = (
                "receive nominal reads no stamps: every message is read as tau old, whatever "
                "its real age"
            )
            if self.offsets.any() or self.drifting:
                text += (
                    " (it ignores the clock offsets only because it ignores every message's "
                    "age: that is not robustness)"
                )
            out.append(text)
        elif self.estimating:
            ex = self.clock_exact_from()
            bad = [] if ex is None else [i for i in range(1, len(ex)) if ex[i] < 0]
            if bad:
                out.append(
                    f"the counters of agent{'s' if len(bad) > 1 else ''} "
                    f"{', '.join(map(str, bad))} are not aligned at the end of the run"
                )
        else:
            offs = [i for i in range(1, len(self.offsets)) if self.offsets[i]]
            if offs:
                out.append(
                    "clock offsets bias the ages the receivers compute (agents "
                    f'{", ".join(map(str, offs))}; clock = "estimate" aligns the counters)'
                )
            if self.drifting:
                assert self.drifts is not None
                dr = [i for i in range(1, len(self.drifts)) if self.drifts[i]]
                out.append(
                    f"the counters of agent{'s' if len(dr) > 1 else ''} "
                    f'{", ".join(map(str, dr))} drift (clock = "estimate" tracks them)'
                )
        if self.receive == "nominal":
            older = np.zeros(len(self.channels), dtype=np.int64)
            younger = older
        else:
            older, younger = self.older_steps(), self.younger_steps()
        missing = self.missing_steps()
        tb = np.array([ch.bound for ch in self.channels])
        if older.any():
            ages, start = self._judged()
            k = np.arange(ages.shape[0])[:, None]
            big = np.where((k >= start) & (ages > tb), ages, -1).max(axis=0)
            e = int(np.argmax(older))
            j, i = edges[e]
            out.append(
                f"messages older than tau_bar on {plural(int((older > 0).sum()), 'edge')} "
                f"({j}->{i}: {plural(int(older[e]), 'step')}, ages up to {int(big[e])} > "
                f"tau_bar = {int(tb[e])})"
            )
        if younger.any():
            e = int(np.argmax(younger))
            j, i = edges[e]
            out.append(
                f"messages read younger than tau on {plural(int((younger > 0).sum()), 'edge')} "
                f"({j}->{i}: {plural(int(younger[e]), 'step')}; biased ages)"
            )
        if missing.any():
            e = int(np.argmax(missing))
            j, i = edges[e]
            out.append(
                f"no message yet when due on {plural(int((missing > 0).sum()), 'edge')} "
                f"({j}->{i}: {plural(int(missing[e]), 'step')} before the first arrival)"
            )
        return out


def _edge_label(edge: tuple[int, int]) -> str:
    return f"{edge[0]}->{edge[1]}"


def _longest(bounds: dict[tuple[int, int], int]) -> dict[int, int]:
    """Lemma 1's ``T_i``: the longest path from node 0 in the weights ``bounds``."""
    preds: dict[int, list[tuple[int, int]]] = {}
    for (j, i), b in bounds.items():
        preds.setdefault(i, []).append((j, b))
    T = {0: 0}
    for i in _topological(bounds):
        if i:
            T[i] = max(T[j] + b for j, b in preds.get(i, []))
    return T


def _topological(bounds: dict[tuple[int, int], Any]) -> list[int]:
    """Nodes of the edges ``bounds`` in a topological order (node 0 first)."""
    from predsync.scenario.graph import dag_order

    nodes = sorted({n for e in bounds for n in e})
    return dag_order({e: 1 for e in bounds}, nodes)
