"""Cyclone DDS transport of one process: a writer per out-edge, a reader per in-edge.

The process joins the run's domain with one participant, creates the edge topics of
:mod:`predsync.live.messages`, and is *ready* when every writer has matched its reader and
every reader its writer (publication- and subscription-matched status, waited for on a
DDS wait set: never a sleep). Received samples are taken as they come while the process
waits for its next deadline, each with its wall-clock receive time and the sender's
source timestamp. With ``clock="server"`` (the exosystem) or ``"client"`` (an agent) it
also carries the time transfer of :mod:`predsync.live.timesync`.

:func:`host_config` is the Cyclone configuration of one host of a run (its address, every
host as a unicast peer, multicast off); :func:`loopback_config` the one of a run on this
host alone.

Examples
--------
A loopback round trip in one process (domain chosen free by :func:`pick_domain`):

>>> import os
>>> dom = pick_domain()
>>> os.environ["CYCLONEDDS_URI"] = loopback_config(2)
>>> a = Transport(dom.id, node=0, out_edges={1: 4}, in_edges={})
>>> b = Transport(dom.id, node=1, out_edges={}, in_edges={0: 4})
>>> a.wait_matched(10.0); b.wait_matched(10.0)
>>> from predsync.simulation.nodes import Message
>>> a.send(5, {1: Message(5, np.ones((2, 2)))})
>>> got = []
>>> while not got:
...     got = b.poll(1_000_000_000)
>>> got[0].source, got[0].stamp, got[0].payload.shape
(0, 5, (2, 2))
>>> a.close(); b.close(); dom.release()
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
import socket
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from cyclonedds.core import (
    DDSException,
    DDSStatus,
    InstanceState,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from predsync.core.errors import PredsyncError
from predsync.live.messages import (
    CLOCK_REQUEST,
    ClockSync,
    Window,
    clock_qos,
    clock_reply_topic,
    edge_qos,
    payload,
    to_window,
    topic_name,
)

__all__ = [
    "MAX_DOMAIN",
    "Received",
    "Transport",
    "Domain",
    "pick_domain",
    "claim_domain",
    "loopback_config",
    "host_config",
    "check_config",
    "MAX_PER_HOST",
]

#: the largest domain id whose ports fit (Cyclone: 7400 + 250 * domain + ... < 65536)
MAX_DOMAIN = 232
#: the largest participant index of one host in one domain (index 120 would take the ports
#: of the next domain: 7400 + 250 (d + 1); Cyclone does not check)
MAX_PARTICIPANT_INDEX = 119
#: processes of one run on one host: the index range covers them with two to spare (two
#: processes that start together can each take half of an index's port pair)
MAX_PER_HOST = MAX_PARTICIPANT_INDEX - 2
#: Cyclone's default participant lease (s); a run uses at least this
DEFAULT_LEASE_S = 10.0
#: seconds between a waiting node's reports of what is not matched yet
PROGRESS_S = 5.0


def _discovery_port(domain: int, index: int = 0) -> int:
    """Cyclone's unicast discovery port of participant ``index`` (RTPS defaults)."""
    return 7400 + 250 * domain + 10 + 2 * index


@dataclass
class Domain:
    """A DDS domain id held for one run (a lock file; :meth:`release` frees it)."""

    id: int
    _fd: int | None = None

    def release(self) -> None:
        """Free the domain for other runs."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None


def _lock_dir() -> Path:
    d = Path(tempfile.gettempdir()) / "predsync-live-domains"
    d.mkdir(exist_ok=True)
    return d


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def claim_domain(domain: int) -> Domain | None:
    """Hold ``domain`` if no other run holds it and no participant uses it, else ``None``."""
    fd = os.open(_lock_dir() / f"{domain}.lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    if not _port_free(_discovery_port(domain)):
        os.close(fd)
        return None
    return Domain(domain, fd)


def pick_domain(rng: random.Random | None = None) -> Domain:
    """A free DDS domain id in ``1..MAX_DOMAIN`` (random order; 0 is ROS 2's default).

    Free means: no other predsync run holds it (a lock file in the temporary folder) and
    no participant listens on its first discovery port.
    """
    ids = list(range(1, MAX_DOMAIN + 1))
    (rng or random.Random()).shuffle(ids)
    for d in ids:
        dom = claim_domain(d)
        if dom is not None:
            return dom
    raise PredsyncError("--domain: every DDS domain 1..232 is in use on this host")


def host_config(
    address: str, peers: list[str], max_per_host: int, lease_s: float = DEFAULT_LEASE_S
) -> str:
    """The Cyclone DDS configuration of one host of a run (XML text).

    ``address``: the interface this host's participants use; ``peers``: every host's
    address (this one included); ``max_per_host``: processes on the most populated host
    (the participant index range, the same on every host); ``lease_s``: the participant
    lease (a node silent for longer is unmatched).

    Examples
    --------
    >>> xml = host_config("10.0.0.2", ["10.0.0.1", "10.0.0.2"], 4)
    >>> '<NetworkInterface address="10.0.0.2"/>' in xml, xml.count("<Peer "), "10</Max" in xml
    (True, 2, True)
    """
    if max_per_host > MAX_PER_HOST:
        raise PredsyncError(
            f"hosts: at most {MAX_PER_HOST} processes of a run fit on one host in one DDS "
            f"domain (Cyclone's participant indices 0..{MAX_PARTICIPANT_INDEX}), this run "
            f"puts {max_per_host} on one; spread them over more hosts"
        )
    text = resources.files("predsync.live").joinpath("cyclonedds-host.xml").read_text()
    return (
        text.replace("{address}", address)
        .replace("{peers}", "".join(f'<Peer address="{p}"/>' for p in peers))
        .replace("{max_participant_index}", str(max(max_per_host + 2, 10)))
        .replace("{lease}", f"{max(lease_s, DEFAULT_LEASE_S):g}s")
    )


def loopback_config(processes: int, lease_s: float = DEFAULT_LEASE_S) -> str:
    """The configuration of a run on this host alone: every packet on 127.0.0.1."""
    return host_config("127.0.0.1", ["127.0.0.1"], processes, lease_s)


def check_config(uri: str, domain: int) -> None:
    """Create (and delete) a participant with ``CYCLONEDDS_URI = uri`` in ``domain``.

    Raises :class:`PredsyncError` with Cyclone's own reason if it refuses.
    """
    with tempfile.TemporaryFile() as err:
        saved_fd, saved_uri = os.dup(2), os.environ.get("CYCLONEDDS_URI")
        os.environ["CYCLONEDDS_URI"] = uri
        os.dup2(err.fileno(), 2)
        try:
            dp = DomainParticipant(domain)
            del dp
            ok = True
        except DDSException:
            ok = False
        finally:
            os.dup2(saved_fd, 2)
            os.close(saved_fd)
            if saved_uri is None:
                os.environ.pop("CYCLONEDDS_URI", None)
            else:
                os.environ["CYCLONEDDS_URI"] = saved_uri
        if not ok:
            err.seek(0)
            lines = [ln.strip() for ln in err.read().decode(errors="replace").splitlines()]
            reason = next((ln for ln in reversed(lines) if ln), "no reason given")
            # Cyclone's log lines start with a timestamp, the domain and the program name
            reason = reason.split(": ", 1)[-1] if "]" in reason else reason
            raise PredsyncError(f"Cyclone DDS refused its configuration ({reason})")


@dataclass(frozen=True)
class Received:
    """One sample as taken: sender, stamp, payload, receive time and source time (ns)."""

    source: int
    stamp: int
    payload: np.ndarray
    recv_ns: int
    src_ns: int


class Transport:
    """One participant, a writer per out-edge and a reader per in-edge.

    Parameters
    ----------
    domain : int
    node : int
        This process's node id.
    out_edges, in_edges : mapping ``{peer: bound}``
        The edges' design bounds ``tau_bar`` (history depth, :func:`edge_qos`).
    clock : ``"server"``, ``"client"`` or None
        The time transfer's endpoints: the exosystem's (a reader of every agent's requests,
        a writer of each agent's replies) or an agent's (a request writer, a reply reader).
    agents : sequence of int
        The server's clients.
    stall : int
        Periods of a stall that lose no message (history depth, :func:`edge_qos`).
    """

    def __init__(
        self,
        domain: int,
        node: int,
        out_edges: Mapping[int, int],
        in_edges: Mapping[int, int],
        clock: str | None = None,
        agents: Sequence[int] = (),
        stall: int = 0,
    ) -> None:
        self.node = node
        try:
            self.participant = DomainParticipant(domain)
        except DDSException:
            raise PredsyncError(
                f"node {node}: Cyclone DDS cannot create a participant in domain {domain}"
            ) from None
        dp = self.participant
        self.writers: dict[int, DataWriter] = {}
        self.readers: dict[int, DataReader] = {}
        self._conds: dict[int, ReadCondition] = {}
        self.waitset = WaitSet(dp)
        self._matched = WaitSet(dp)
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        for r, bound in sorted(out_edges.items()):
            qos = edge_qos(bound, stall)
            w = DataWriter(dp, Topic(dp, topic_name(node, r), Window, qos=qos), qos=qos)
            w.set_status_mask(DDSStatus.PublicationMatched)
            self._matched.attach(w)
            self.writers[r] = w
        for j, bound in sorted(in_edges.items()):
            qos = edge_qos(bound, stall)
            rd = DataReader(dp, Topic(dp, topic_name(j, node), Window, qos=qos), qos=qos)
            rd.set_status_mask(DDSStatus.SubscriptionMatched)
            self._matched.attach(rd)
            self.readers[j] = rd
            self._conds[j] = cond = ReadCondition(rd, mask)
            self.waitset.attach(cond)
        self.clock = clock
        self.agents = [int(a) for a in agents]
        self.clock_reader: DataReader | None = None
        self.clock_writers: dict[int, DataWriter] = {}
        if clock is not None:
            cq = clock_qos()
            if clock == "server":
                ask, answer = CLOCK_REQUEST, {a: clock_reply_topic(a) for a in self.agents}
            else:
                ask, answer = clock_reply_topic(node), {0: CLOCK_REQUEST}
            crd: DataReader = DataReader(dp, Topic(dp, ask, ClockSync, qos=cq), qos=cq)
            rd = crd
            rd.set_status_mask(DDSStatus.SubscriptionMatched)
            self._matched.attach(rd)
            self.clock_reader = rd
            self._conds[-1] = cond = ReadCondition(rd, mask)
            self.waitset.attach(cond)
            for a, name in answer.items():
                topic: Topic = Topic(dp, name, ClockSync, qos=cq)
                cw = DataWriter(dp, topic, qos=cq)
                cw.set_status_mask(DDSStatus.PublicationMatched)
                self._matched.attach(cw)
                self.clock_writers[a] = cw

    def unmatched(self) -> list[str]:
        """The edges not matched yet, as ``"j->i"``."""
        out = [
            f"{self.node}->{r}"
            for r, w in self.writers.items()
            if w.get_publication_matched_status().current_count < 1
        ]
        out += [
            f"{j}->{self.node}"
            for j, rd in self.readers.items()
            if rd.get_subscription_matched_status().current_count < 1
        ]
        rd = self.clock_reader
        if rd is None:
            return out
        got = rd.get_subscription_matched_status().current_count
        if self.clock == "server":
            if got < len(self.agents):
                out.append(f"clock requests of {len(self.agents) - got} agent(s)")
            out += [
                f"clock 0->{a}"
                for a, w in self.clock_writers.items()
                if w.get_publication_matched_status().current_count < 1
            ]
        else:
            if got < 1:
                out.append(f"clock 0->{self.node}")
            if self.clock_writers[0].get_publication_matched_status().current_count < 1:
                out.append(f"clock {self.node}->0")
        return out

    def wait_matched(
        self, timeout_s: float, progress: Callable[[list[str]], None] | None = None
    ) -> None:
        """Block until every edge is matched; :class:`PredsyncError` after ``timeout_s``.

        ``progress(missing)`` is called every :data:`PROGRESS_S` seconds while waiting.
        """
        t0 = time.monotonic()
        end = t0 + timeout_s
        told = t0
        while missing := self.unmatched():
            now = time.monotonic()
            left = end - now
            if left <= 0:
                raise PredsyncError(
                    f"node {self.node}: DDS discovery did not match edge(s) "
                    f"{', '.join(missing)} within {timeout_s:g} s"
                )
            if progress is not None and now - told >= PROGRESS_S:
                told = now
                progress(missing)
            self._matched.wait(int(min(left, 0.5) * 1e9))

    def send(self, k: int, outbox: Mapping) -> None:
        """Publish the messages of step ``k`` on the out-edges
        (:class:`predsync.simulation.nodes.Message`, stamp ``k``)."""
        for r, msg in outbox.items():
            self.writers[r].write(to_window(self.node, r, msg.stamp, msg.payload))

    def take(self) -> list[Received]:
        """Every sample that has arrived, without waiting."""
        out: list[Received] = []
        for j, rd in self.readers.items():
            samples = rd.take(N=256)
            if not samples:
                continue
            now = time.time_ns()
            for s in samples:
                info = getattr(s, "sample_info", None)
                if info is None or not info.valid_data:
                    continue
                out.append(Received(j, int(s.stamp), payload(s), now, int(info.source_timestamp)))
        return out

    def poll(self, timeout_ns: int) -> list[Received]:
        """Wait up to ``timeout_ns`` for data, then take every edge sample that has arrived
        (time-transfer samples wait for :meth:`take_clock`)."""
        if self.readers or self.clock_reader is not None:
            self.waitset.wait(max(int(timeout_ns), 0))
        else:
            time.sleep(max(timeout_ns, 0) / 1e9)
        return self.take()

    def take_clock(self) -> list[ClockSync]:
        """The time-transfer samples that have arrived (requests or replies)."""
        if self.clock_reader is None:
            return []
        return [
            s
            for s in self.clock_reader.take(N=256)
            if getattr(getattr(s, "sample_info", None), "valid_data", False)
        ]

    def send_clock(self, to: int, sample: ClockSync) -> None:
        """Write a time-transfer sample: a reply to agent ``to`` (server), a request (client)."""
        self.clock_writers[to].write(sample)

    def close(self) -> None:
        """Delete the participant and everything in it."""
        dp = getattr(self, "participant", None)
        if dp is None:
            return
        del self.waitset, self._matched
        self._conds.clear()
        self.readers.clear()
        self.writers.clear()
        self.clock_writers.clear()
        self.clock_reader = None
        with contextlib.suppress(Exception):
            dp.__del__()  # deletes the participant and every entity in it, now
        del self.participant
