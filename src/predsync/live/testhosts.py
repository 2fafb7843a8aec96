"""Test hosts on one machine: Linux network namespaces joined by a bridge (needs root).

``predsync live --make-test-hosts N`` and the fleet tests use them to run a live run on
``N`` "hosts" without a second machine. Host ``i`` (``1..N``) is the namespace
``pst<pid>h<i>`` with one veth ``pst<pid>v<i>`` whose peer ``pst<pid>p<i>`` sits on the bridge
``pst<pid>br`` of the root namespace; its address is ``10.231.<k>.<i>/24`` with ``k`` chosen
so that no interface of the machine, in any namespace, has an address in ``10.231.<k>.0/24``.
The bridge has no address: the hosts reach each other and nothing else. A process is started
on host ``i`` with ``ip netns exec pst<pid>h<i> CMD``, which execs ``CMD`` (its pid, parent,
signals and ``PR_SET_PDEATHSIG`` are those of a direct child).

* Every peer has a permanent neighbour entry (fixed MAC addresses) instead of ARP: the
  kernel's neighbour table is shared by every namespace (``gc_thresh3``, 1024 entries
  machine-wide), which a full mesh of many hosts overflows.
* :class:`TestHosts` removes what it made on every exit path of its ``with`` block
  (exceptions, ``KeyboardInterrupt``, the CLI's ``SIGTERM``/``SIGHUP``); signals are held
  while namespaces are created or removed, so neither is left half done. A ``SIGKILL``
  cannot be caught: :func:`sweep` (run before every creation) removes what processes that
  are gone left behind.
* ``keep=True`` (``predsync live --make-test-hosts N --hosts H.toml``) makes hosts that stay
  until ``predsync live --remove-test-hosts H.toml``; they are named ``psk<pid>...`` and the
  sweep leaves them alone.

Every datagram of the reachability check goes between the hosts' own addresses.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from predsync.core.errors import PredsyncError
from predsync.live.hosts import Host, HostPlan, hosts_toml, parse_hosts

__all__ = ["TestHosts", "namespaces_unavailable", "sweep", "remove_test_hosts", "MAX_HOSTS"]

#: the most hosts one set may have (one /24, addresses .1 .. .250)
MAX_HOSTS = 250
CLONE_NEWNET = 0x40000000
#: UDP port of the reachability check (below Cyclone's 7400 + 250 d + ...)
PROBE_PORT = 7399
SUBNET = "10.231"
_SIGNALS = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}


def _ip(args: list[str], text: str | None = None, check: bool = True) -> str:
    r = subprocess.run(["ip", *args], input=text, capture_output=True, text=True)
    if check and r.returncode != 0:
        what = " ".join(r.stderr.split()) or f"exit code {r.returncode}"
        raise PredsyncError(f"test hosts: `ip {' '.join(args)}` failed: {what}")
    return r.stdout


def namespaces_unavailable() -> str | None:
    """Why test hosts cannot be made here (``None``: they can)."""
    if os.geteuid() != 0:
        return f"network namespaces need root (this process runs as uid {os.geteuid()})"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed"
    if not Path("/proc/self/ns/net").exists():
        return "this kernel has no network namespaces"
    return None


@contextlib.contextmanager
def _held_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP meanwhile (delivered when the block ends)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _namespaces() -> list[str]:
    return [ln.split()[0] for ln in _ip(["netns", "list"], check=False).splitlines() if ln.strip()]


def _used_subnets() -> set[int]:
    """The ``k`` of every ``10.231.k.x`` address on the machine, in any namespace."""
    outs = [_ip(["-o", "addr"], check=False)]
    outs += [_ip(["-n", ns, "-o", "addr"], check=False) for ns in _namespaces()]
    return {int(m) for out in outs for m in re.findall(r"10\.231\.(\d+)\.\d+", out)}


def sweep() -> list[str]:
    """Remove the test hosts and bridges (``pst<pid>...``) of processes that are gone."""
    links = _ip(["-o", "link"], check=False)
    found = [n for n in _namespaces() if re.fullmatch(r"pst\d+h\d+", n)]
    found += re.findall(r"\d+: (pst\d+(?:br|p\d+))[:@]", links)
    gone = []
    for name in found:
        m = re.match(r"pst(\d+)", name)
        assert m is not None  # matched above
        if not Path(f"/proc/{m.group(1)}").exists():
            gone.append(name)
    if gone:
        cmds = [
            f"netns del {n}" if re.fullmatch(r"pst\d+h\d+", n) else f"link del {n}" for n in gone
        ]
        _ip(["-force", "-batch", "-"], "\n".join(cmds) + "\n", check=False)
    return gone


@contextlib.contextmanager
def _creation_lock() -> Iterator[None]:
    """One creator at a time on this machine (the choice of ``k`` and the creation)."""
    fd = os.open(Path(tempfile.gettempdir()) / "predsync-test-hosts.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


class TestHosts:
    """``n`` namespace hosts on a bridge; a context manager that always removes them.

    Parameters
    ----------
    n : int
        ``1..MAX_HOSTS`` hosts.
    keep : bool
        Hosts that outlive this process (``psk<pid>...``, removed by
        :func:`remove_test_hosts`); :meth:`__exit__` then removes them only on failure.
    """

    __test__ = False  # not a pytest class

    def __init__(self, n: int, keep: bool = False) -> None:
        if not 1 <= n <= MAX_HOSTS:
            raise PredsyncError(f"--make-test-hosts: expected 1..{MAX_HOSTS} hosts, got {n}")
        self.n = n
        self.keep = keep
        self.tag = os.getpid()
        p = f"{'psk' if keep else 'pst'}{self.tag}"
        self.bridge = f"{p}br"
        self.names = [f"{p}h{i}" for i in range(1, n + 1)]
        self.veths = [f"{p}v{i}" for i in range(1, n + 1)]
        self.ports = [f"{p}p{i}" for i in range(1, n + 1)]
        t = self.tag
        mac = f"02:{(t >> 16) & 255:02x}:{(t >> 8) & 255:02x}:{t & 255:02x}"
        self.macs = [f"{mac}:{i >> 8:02x}:{i & 255:02x}" for i in range(1, n + 1)]
        self.addresses: list[str] = []
        self.created = False
        self.timings: dict[str, float] = {}

    # -- life cycle --------------------------------------------------------------------
    def up(self, probe_timeout: float = 10.0) -> TestHosts:
        """Create the hosts and check that every one reaches every other."""
        why = namespaces_unavailable()
        if why is not None:
            raise PredsyncError(f"--make-test-hosts: {why}")
        t0 = time.monotonic()
        with _creation_lock(), _held_signals():
            sweep()
            used = _used_subnets()
            free = [k for k in range(1, 255) if k not in used]
            if not free:
                raise PredsyncError(f"test hosts: every subnet {SUBNET}.1..254.0/24 is in use")
            k = free[self.tag % len(free)]
            self.addresses = [f"{SUBNET}.{k}.{i}" for i in range(1, self.n + 1)]
            self.created = True  # from here on there may be something to remove
            try:
                self._create()
            except BaseException:
                self.down()
                raise
        self.timings["create_s"] = time.monotonic() - t0
        try:
            self.timings["probe_s"] = self.probe(probe_timeout)
        except BaseException:
            self.down()
            raise
        return self

    def _create(self) -> None:
        cmds = [f"link add {self.bridge} type bridge", f"link set {self.bridge} up"]
        for ns, v, p, mac in zip(self.names, self.veths, self.ports, self.macs, strict=True):
            cmds += [
                f"netns add {ns}",
                f"link add {v} address {mac} type veth peer name {p}",
                f"link set {v} netns {ns}",
                f"link set {p} master {self.bridge}",
                f"link set {p} up",
            ]
        _ip(["-batch", "-"], "\n".join(cmds) + "\n")
        for ns, v, a in zip(self.names, self.veths, self.addresses, strict=True):
            cmds = [f"addr add {a}/24 dev {v}", f"link set {v} up", "link set lo up"]
            cmds += [
                f"neigh replace {b} lladdr {m} dev {v} nud permanent"
                for b, m in zip(self.addresses, self.macs, strict=True)
                if b != a
            ]
            _ip(["-n", ns, "-batch", "-"], "\n".join(cmds) + "\n")

    def down(self) -> None:
        """Remove the namespaces (their veths go with them) and the bridge; idempotent."""
        if not self.created:
            return
        t0 = time.monotonic()
        with _held_signals():
            # the bridge ports go with the namespaces only when the kernel gets to it:
            # deleting them (their veth pairs) leaves the root namespace clean at once
            cmds = [f"link del {p}" for p in self.ports]
            cmds += [f"netns del {ns}" for ns in self.names] + [f"link del {self.bridge}"]
            _ip(["-force", "-batch", "-"], "\n".join(cmds) + "\n", check=False)
            self.created = False
        self.timings["down_s"] = time.monotonic() - t0

    def probe(self, timeout: float = 10.0) -> float:
        """Seconds until every host received a UDP datagram from every other host."""
        socks: list[socket.socket] = []
        errors: list[BaseException] = []

        def make() -> None:  # a thread of its own enters each namespace (setns)
            libc = ctypes.CDLL(None, use_errno=True)
            try:
                for ns in self.names:
                    fd = os.open(f"/run/netns/{ns}", os.O_RDONLY)
                    try:
                        if libc.setns(fd, CLONE_NEWNET) != 0:
                            raise OSError(ctypes.get_errno(), f"setns({ns})")
                    finally:
                        os.close(fd)
                    socks.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            except BaseException as exc:  # reported below
                errors.append(exc)

        th = threading.Thread(target=make)
        th.start()
        th.join()
        try:
            if errors:
                raise PredsyncError(f"test hosts: cannot enter a namespace ({errors[0]})")
            for s, a in zip(socks, self.addresses, strict=True):
                s.bind((a, PROBE_PORT))
                s.setblocking(False)
            need = {(i, j) for i in range(self.n) for j in range(self.n) if i != j}
            t0 = time.monotonic()
            next_send = 0.0
            while need:
                now = time.monotonic()
                if now - t0 > timeout:
                    i, j = min(need)
                    raise PredsyncError(
                        f"test hosts: {self.addresses[j]} did not hear {self.addresses[i]} "
                        f"within {timeout:g} s ({len(need)} pairs not reached)"
                    )
                if now >= next_send:
                    for i, j in need:
                        with contextlib.suppress(OSError):
                            socks[i].sendto(f"{i} {j}".encode(), (self.addresses[j], PROBE_PORT))
                    next_send = now + 0.05
                ready, _, _ = select.select(socks, [], [], 0.01)
                for s in ready:
                    with contextlib.suppress(OSError, ValueError):
                        while True:
                            data, src = s.recvfrom(64)
                            i, j = map(int, data.split())
                            if src[0] == self.addresses[i]:
                                need.discard((i, j))
            return time.monotonic() - t0
        finally:
            for s in socks:
                s.close()

    def __enter__(self) -> TestHosts:
        return self.up()

    def __exit__(self, *exc: object) -> None:
        if not self.keep or exc[0] is not None:
            self.down()

    # -- as hosts of a run -------------------------------------------------------------
    def host_list(self) -> list[Host]:
        """The hosts ``h1..hN``, each started through ``ip netns exec``."""
        return [
            Host(f"h{i + 1}", a, f"ip netns exec {ns} {{cmd}}")
            for i, (ns, a) in enumerate(zip(self.names, self.addresses, strict=True))
        ]

    def placement(self) -> dict[str, Any]:
        """The exosystem on ``h1``, the agents round robin over the other hosts."""
        rest = [f"h{i}" for i in range(2, self.n + 1)] or ["h1"]
        return {"0": "h1", "rest": rest}

    def record(self) -> dict[str, Any]:
        """What was made (a hosts file's ``[test_hosts]``: for :func:`remove_test_hosts`)."""
        return {"namespaces": list(self.names), "bridge": self.bridge}

    def plan(self, nodes: int) -> HostPlan:
        """These hosts for nodes ``0..nodes`` (:meth:`placement`)."""
        data = {
            "hosts": [vars(h) for h in self.host_list()],
            "placement": self.placement(),
            "test_hosts": self.record(),
        }
        return parse_hosts(data, f"{self.n} test hosts", nodes)

    def hosts_file(self) -> str:
        """The text of a hosts file for these hosts."""
        return hosts_toml(self.host_list(), self.placement(), self.record())


def remove_test_hosts(data: dict[str, Any], where: str) -> list[str]:
    """Remove the test hosts a hosts file records (its ``[test_hosts]`` table)."""
    rec = data.get("test_hosts")
    if not isinstance(rec, dict) or not isinstance(rec.get("namespaces"), list):
        raise PredsyncError(
            f"{where}: has no [test_hosts] table (not written by --make-test-hosts)"
        )
    names = [str(n) for n in rec["namespaces"]]
    bridge = str(rec.get("bridge", ""))
    for n in [*names, bridge]:
        if not re.fullmatch(r"ps[kt]\d+(h\d+|br)", n):
            raise PredsyncError(f"{where}: test_hosts names {n!r}, not a predsync test host")
    why = namespaces_unavailable()
    if why is not None:
        raise PredsyncError(f"{where}: cannot remove its test hosts: {why}")
    present = set(_namespaces())
    ports = re.findall(
        rf"\d+: ({re.escape(bridge[:-2])}p\d+)[:@]", _ip(["-o", "link"], check=False)
    )
    cmds = [f"link del {p}" for p in ports]
    cmds += [f"netns del {n}" for n in names if n in present] + [f"link del {bridge}"]
    with _held_signals():
        _ip(["-force", "-batch", "-"], "\n".join(cmds) + "\n", check=False)
    left = [n for n in names if n in set(_namespaces())]
    if left:
        raise PredsyncError(f"{where}: test hosts {', '.join(left)} could not be removed")
    return [n for n in names if n in present]
