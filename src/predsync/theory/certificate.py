"""The exactness test of Lemma 1 over all agent edges at once (docs/theory.md#exactness-test).

For an agent edge ``(i, r)`` with horizon ``t = tau_bar_{i,r}`` (``tau_{i,r}`` in the ideal
network, docs/networks.md), the prediction ``Xi_{i,r}(k)`` sent at ``k`` is *exact* when

    ``|Xi_{i,r}(k) - xi_i(k + t)| <= EXACT_RTOL (1 + |xi_i(k + t)|)``,

and ``prediction_exact_from`` is the smallest ``k0`` with the test passing for every
``k0 <= k <= K - t`` (``None`` if it fails at ``k = K - t`` or ``K < t``).

Two ways to the same numbers, sharing :func:`passes` and :func:`exact_from`:

* :func:`exactness_of_history`, from recorded predictions (blocks of edges, every step at
  once), and
* :class:`Certifier`, fed step by step by an engine (a ring of the last ``max t + 1``
  predictions): the certificate of a run that does not keep the prediction history.

Examples
--------
>>> xi = np.zeros((6, 2, 1)); xi[:, 0, 0] = np.arange(6.0)
>>> P = np.zeros((6, 1, 1)); P[:, 0, 0] = np.arange(6.0) + 2; P[0, 0, 0] = 9
>>> exactness_of_history(P, np.array([2]), np.array([1]), xi).tolist()
[1]
>>> c = Certifier(np.array([2]), np.array([1]), q=1)
>>> for k in range(6):
...     c.step(k, xi[k], P[k])
>>> c.result().tolist()
[1]
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "GUARANTEE",
    "EXACT_RTOL",
    "MIN_SAMPLES",
    "NEVER",
    "Certifier",
    "comparable_samples",
    "errors_of_history",
    "exact_from",
    "exactness_of_history",
    "norms",
    "passes",
]

#: the guarantee of the claim (docs/networks.md#exactness-under-bounded-jitter), in the one
#: wording ``predsync analyze`` (what the design guarantees, and when) and ``predsync run``
#: (whether this run had it) share
GUARANTEE = "exact from T_i(tau_bar) with no fill (Lemma 1, docs/networks.md)"
#: tolerance of the exactness test, ``|Xi - xi| <= EXACT_RTOL (1 + |xi|)``
EXACT_RTOL = 1e-9
#: ``prediction_exact_from`` of an edge that is not exact at ``k = K - t`` (as an integer)
NEVER = -1
#: the fewest comparable samples (steps ``k0..K - t`` that were tested) a certificate calls
#: an edge exact on; fewer: "not enough samples"
MIN_SAMPLES = 10

Array = np.ndarray


def norms(a: Array) -> Array:
    """Euclidean norms over the last axis, as ``sqrt`` of ``einsum`` sums (several times
    faster than ``np.linalg.norm`` over a last axis of length ``q``)."""
    return np.sqrt(np.einsum("...i,...i->...", a, a))


def passes(P: Array, target: Array, target_norm: Array | None = None) -> Array:
    """The exactness test on the last axis: ``|P - target| <= EXACT_RTOL (1 + |target|)``.

    ``target_norm``: ``|target|`` if known. A ``nan`` never passes.
    """
    tn = norms(target) if target_norm is None else target_norm
    return norms(P - target) <= EXACT_RTOL * (1.0 + tn)


def comparable_samples(k0: int, horizon: int, K: int) -> int:
    """The steps ``k0..K - t`` at which an edge exact from ``k0`` was tested (its evidence).

    Examples
    --------
    >>> comparable_samples(593, 5, 600), comparable_samples(4, 3, 300) >= MIN_SAMPLES
    (3, True)
    """
    return max(0, K - horizon - k0 + 1)


def exact_from(last_bad: Array, last_ok: Array) -> Array:
    """``k0`` per edge from the last failing step (``-1``: none) and whether the last test
    (at ``k = K - t``) passed; :data:`NEVER` where it did not (or nothing was tested)."""
    return np.where(last_ok, last_bad + 1, NEVER)


def _history_blocks(P: Any, horizon: Array, source: Array, xi: Array):
    """Blocks of edges of a recorded history: ``(slice, P, target, tested)`` with ``P`` and
    ``target = xi_i(min(k + t, K))`` ``(K+1, b, q)`` and ``tested = k <= K - t``."""
    rows = xi.shape[0]
    K = rows - 1
    q = xi.shape[2] if xi.ndim == 3 else 1
    block = max(1, 2**21 // max(1, rows * q))  # edges per block: temporaries stay small
    k = np.arange(rows)[:, None]
    for e0 in range(0, len(horizon), block):
        sl = slice(e0, min(len(horizon), e0 + block))
        t, src = horizon[sl], source[sl]
        if isinstance(P, np.ndarray):
            Pb = P[:, sl]
        else:
            Pb = np.stack([P[n] for n in range(sl.start, sl.stop)], axis=1)
        yield sl, Pb, xi[np.minimum(k + t, K), src - 1], k <= K - t


def exactness_of_history(P: Any, horizon: Array, source: Array, xi: Array) -> Array:
    """``prediction_exact_from`` of every edge from its whole history.

    Parameters
    ----------
    P : (K+1, E, q) array, or a sequence of ``E`` arrays ``(K+1, q)``
        ``Xi_{i,r}(k)`` per edge.
    horizon : (E,) int array
        ``t = tau_bar_{i,r}``.
    source : (E,) int array
        The sender ``i`` (1-based).
    xi : (K+1, N, q) array
        The observers.

    Returns
    -------
    (E,) int array
        ``k0``, :data:`NEVER` for none.
    """
    horizon = np.asarray(horizon, dtype=np.int64)
    source = np.asarray(source, dtype=np.int64)
    K = xi.shape[0] - 1
    out = np.full(horizon.size, NEVER, dtype=np.int64)
    for sl, Pb, target, tested in _history_blocks(P, horizon, source, xi):
        ok = passes(Pb, target)
        bad = tested & ~ok
        last_bad = np.where(bad.any(axis=0), K - np.argmax(bad[::-1], axis=0), -1)
        last_k = K - horizon[sl]
        last_ok = (last_k >= 0) & ok[np.maximum(last_k, 0), np.arange(last_k.size)]
        out[sl] = exact_from(last_bad, last_ok)
    return out


def errors_of_history(P: Any, horizon: Array, source: Array, xi: Array) -> Array:
    """``|Xi_{i,r}(k) - xi_i(k + t)|`` ``(K+1, E)``; ``nan`` where ``k + t > K`` (arguments
    as for :func:`exactness_of_history`)."""
    horizon = np.asarray(horizon, dtype=np.int64)
    source = np.asarray(source, dtype=np.int64)
    out = np.full((xi.shape[0], horizon.size), np.nan)
    for sl, Pb, target, tested in _history_blocks(P, horizon, source, xi):
        out[:, sl] = np.where(tested, np.linalg.norm(Pb - target, axis=-1), np.nan)
    return out


class Certifier:
    """The exactness test, step by step, without the prediction history.

    At step ``k`` an engine calls :meth:`step` with ``xi(k)`` and the predictions sent at
    ``k``; the predictions due at ``k`` (sent at ``k - t``, kept in a ring of the last
    ``max t + 1`` steps) are tested against ``xi_i(k)``. After the last step,
    :meth:`result` gives ``prediction_exact_from`` of every edge, as
    :func:`exactness_of_history` does.

    Parameters
    ----------
    horizon, source : (E,) int arrays
        ``t >= 1`` and the sender ``i`` (1-based) of every edge.
    q : int
    stored_after : (E,) int array, optional
        Per edge, the step after which a prediction sent *is* the stored entry its target
        will be read from, bit for bit (the batched engine's steady phase over the ideal
        network, ``k > T_i``: ``Xi_{i,r}(k)`` is read from the history entry
        ``X_i(k + tau_{i,r})``, which no later step rewrites before ``xi_i(k + tau_{i,r})``
        is read from it; docs/theory.md#steady-phase). Those predictions pass without being
        stored or compared (``|Xi - xi| = 0``); default: every prediction is compared.
    """

    def __init__(
        self, horizon: Array, source: Array, q: int, stored_after: Array | None = None
    ) -> None:
        t = np.asarray(horizon, dtype=np.int64)
        if t.size and t.min() < 1:
            raise ValueError("Certifier: every horizon must be at least 1")
        # the edges sorted by horizon: those of one horizon are one block of every slot
        # (read as one slice), and those tested at k (t <= k) are a prefix
        self.order = np.argsort(t, kind="stable")
        self.t = t[self.order]
        self.src0 = np.asarray(source, dtype=np.int64)[self.order] - 1
        big = np.iinfo(np.int64).max // 4
        F = np.full(t.size, big) if stored_after is None else np.asarray(stored_after)
        self.F = np.minimum(F.astype(np.int64), big)[self.order]
        self.last_sent = int(self.F.max(initial=-1))  # no prediction to keep after it
        values, starts = np.unique(self.t, return_index=True)
        ends = np.append(starts[1:], t.size)[: starts.size]
        self.groups = [
            (int(h), int(a), int(b)) for h, a, b in zip(values, starts, ends, strict=True)
        ]
        self.R = int(t.max(initial=0)) + 1
        self.ring = np.zeros((self.R, t.size, q))  # slot k % R: sent at k (sorted edges)
        self.due = np.zeros((t.size, q))
        self.last_bad = np.full(t.size, -1, dtype=np.int64)  # send step of the last failure
        self.last_ok = np.zeros(t.size, dtype=bool)  # the last test passed
        self.k = -1  # the last step seen
        #: bytes held (the ring)
        self.nbytes = self.ring.nbytes + self.due.nbytes

    def step(self, k: int, xi: Array, P: Array) -> None:
        """Test the predictions due at ``k`` against ``xi(k)`` ``(N, q)``; keep ``P``
        ``(E, q)``, the predictions sent at ``k``."""
        self._test(k, xi)
        if k <= self.last_sent:
            np.take(P, self.order, axis=0, out=self.ring[k % self.R])

    def step_rows(self, k: int, xi: Array, buf: Array, rows: Array) -> None:
        """:meth:`step` with the predictions sent at ``k`` given as rows of ``buf``
        (``P = buf[rows]``, gathered straight into the ring)."""
        self._test(k, xi)
        if k <= self.last_sent:
            np.take(buf, rows[self.order], axis=0, out=self.ring[k % self.R])

    def _test(self, k: int, xi: Array) -> None:
        self.k = k
        n = int(np.searchsorted(self.t, k, side="right"))  # edges with k - t >= 0
        if not n or k - int(self.t[n - 1]) > self.last_sent:  # every due one was stored
            return
        due = self.due
        for h, a, b in self.groups:
            if a >= n:
                break
            due[a:b] = self.ring[(k - h) % self.R, a:b]
        src = self.src0[:n]
        ok = passes(due[:n], np.take(xi, src, axis=0), np.take(norms(xi), src))
        ok |= k - self.t[:n] > self.F[:n]  # stored entries: passed without a test
        self.last_ok[:n] = ok
        fail = np.nonzero(~ok)[0]
        self.last_bad[fail] = k - self.t[fail]

    def result(self) -> Array:
        """``prediction_exact_from`` per edge in the order given (:data:`NEVER`: none),
        after the last step."""
        last = self.k - self.t  # the send step of the last test (K - t)
        ok = np.where(last > self.F, True, self.last_ok) & (last >= 0)
        out = np.empty_like(self.last_bad)
        out[self.order] = exact_from(self.last_bad, ok)
        return out
