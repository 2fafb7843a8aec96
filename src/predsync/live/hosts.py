"""Where the nodes of a live run go: ``predsync live SCENARIO --hosts HOSTS.toml``.

A hosts file names the hosts of a fleet, how to start a process on each, and which node
runs where (docs/live.md#hosts)::

    [[hosts]]
    name = "rsu"
    address = "10.231.0.1"               # the address this host's DDS participants use
    command = "ip netns exec rsu {cmd}"  # how to start a process there (default "{cmd}")
    # python = "/opt/venv/bin/python"    # the interpreter there (default: this one's)

    [[hosts]]
    name = "car1"
    address = "10.231.0.2"
    command = "ssh car1 {cmd}"

    [placement]                          # node -> host; node 0 is the exosystem
    0 = "rsu"
    1 = "car1"
    rest = ["car1"]                      # nodes not named, round robin (default: first host)

``{cmd}`` is the node's command line. As an unquoted word of its own it stands for the
command's words (``ip netns exec rsu python -m predsync.live.agent -``); anywhere else it is
the command line quoted for a shell (``sh -c '{cmd}'``). Over ``ssh`` the remote shell joins
the words again, so the interpreter's path (``python``) should have no spaces. A node reads
its spec and the start and stop commands on stdin and answers on stdout, so any command that
carries both works (``ssh`` and ``ip netns exec`` alike); the launcher writes each host's
Cyclone DDS configuration (:func:`predsync.live.transport.host_config`: its address, every
host's address as a unicast peer, multicast off) into the spec.

Examples
--------
>>> plan = parse_hosts(
...     {
...         "hosts": [
...             {"name": "rsu", "address": "10.231.0.1", "command": "ip netns exec rsu {cmd}"},
...             {"name": "car1", "address": "10.231.0.2"},
...         ],
...         "placement": {"0": "rsu", "rest": ["car1"]},
...     },
...     "H.toml",
...     nodes=4,
... )
>>> plan.describe()
'rsu 10.231.0.1 (node 0), car1 10.231.0.2 (nodes 1..4)'
>>> plan.argv(0, ["python", "-m", "predsync.live.agent", "-"])
['ip', 'netns', 'exec', 'rsu', 'python', '-m', 'predsync.live.agent', '-']
>>> plan.max_per_host
4
"""

from __future__ import annotations

import ipaddress
import json
import re
import shlex
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from predsync.core.errors import PredsyncError

__all__ = ["Host", "HostPlan", "this_host", "load_hosts", "parse_hosts", "hosts_toml"]

HOST_KEYS = ("name", "address", "command", "python")
_MARK = "\x00cmd\x00"
_WORDS = "\x00words\x00"
TOP_KEYS = ("hosts", "placement", "test_hosts")


@dataclass(frozen=True)
class Host:
    """One host: its name, the address its participants use, how to start a process there."""

    name: str
    address: str
    command: str = "{cmd}"
    python: str | None = None

    def argv(self, cmd: list[str]) -> list[str]:
        """``cmd`` started on this host (the words of :attr:`command` around it).

        ``{cmd}`` as an unquoted word of its own stands for the words of ``cmd``; anywhere
        else (``sh -c '{cmd}'``) for ``cmd`` joined into one shell-quoted line.
        """
        line = shlex.join(cmd)
        # an unquoted {cmd} between spaces may become a word of its own; any other is text
        text = re.sub(r"(?<!\S)\{cmd\}(?!\S)", _WORDS, self.command).replace("{cmd}", _MARK)
        out: list[str] = []
        for word in shlex.split(text):
            if word == _WORDS:
                out += cmd
            else:
                out.append(word.replace(_WORDS, line).replace(_MARK, line))
        return out

    @property
    def local(self) -> bool:
        """The process runs on this host, directly (``command = "{cmd}"``)."""
        return self.command.strip() == "{cmd}"

    @property
    def execs_node(self) -> bool:
        """The host's command execs the node (its pid and parent are a direct child's):
        ``{cmd}`` alone, or ``ip netns exec NAME {cmd}``."""
        words = self.command.split()
        netns = words[:3] == ["ip", "netns", "exec"] and words[4:] == ["{cmd}"]
        return words == ["{cmd}"] or netns

    @property
    def on_this_machine(self) -> bool:
        """The process shares this machine's cores: started directly or in a network
        namespace here (``ip netns exec``)."""
        return self.local or self.command.split()[:3] == ["ip", "netns", "exec"]


@dataclass(frozen=True)
class HostPlan:
    """The hosts of a run and the host of every node ``0..N``.

    Attributes
    ----------
    hosts : tuple of Host
    placement : tuple of int
        Per node ``0..N``, the index of its host in :attr:`hosts`.
    source : str or None
        The hosts file (``None``: this host alone).
    test_hosts : dict
        What ``predsync live --make-test-hosts`` made (namespaces and bridge), if it did.
    """

    hosts: tuple[Host, ...]
    placement: tuple[int, ...]
    source: str | None = None
    test_hosts: dict[str, Any] = field(default_factory=dict)

    def host_of(self, node: int) -> Host:
        """The host of ``node``."""
        return self.hosts[self.placement[node]]

    def argv(self, node: int, cmd: list[str]) -> list[str]:
        """The command line that starts ``cmd`` for ``node`` on its host."""
        return self.host_of(node).argv(cmd)

    def nodes_on(self, h: int) -> list[int]:
        """The nodes on host ``h``."""
        return [n for n, p in enumerate(self.placement) if p == h]

    @property
    def max_per_host(self) -> int:
        """Processes on the most populated host."""
        return max(len(self.nodes_on(h)) for h in range(len(self.hosts)))

    @property
    def addresses(self) -> list[str]:
        """Every host's address."""
        return [h.address for h in self.hosts]

    def describe(self) -> str:
        """``rsu 10.231.0.1 (node 0), car1 10.231.0.2 (nodes 1, 3)``: hosts with nodes."""
        parts = []
        for h, host in enumerate(self.hosts):
            nodes = self.nodes_on(h)
            if nodes:
                parts.append(f"{host.name} {host.address} ({_nodes(nodes)})")
        return ", ".join(parts)

    def as_dict(self) -> dict[str, Any]:
        """JSON-able: the hosts, and per node its host's name and address."""
        return {
            "source": self.source,
            "hosts": [dict(vars(h)) for h in self.hosts],
            "nodes": {
                str(n): {"host": self.host_of(n).name, "address": self.host_of(n).address}
                for n in range(len(self.placement))
            },
        }


def _nodes(nodes: list[int]) -> str:
    if len(nodes) == 1:
        return f"node {nodes[0]}"
    if nodes == list(range(nodes[0], nodes[-1] + 1)) and len(nodes) > 2:
        return f"nodes {nodes[0]}..{nodes[-1]}"
    return "nodes " + ", ".join(map(str, nodes))


def this_host(nodes: int) -> HostPlan:
    """Every node ``0..nodes`` on this host, over loopback."""
    return HostPlan((Host("this host", "127.0.0.1"),), (0,) * (nodes + 1))


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise PredsyncError(f"{where}: expected a non-empty string, got {value!r}")
    return value


def parse_hosts(data: Mapping[str, Any], where: str, nodes: int) -> HostPlan:
    """The :class:`HostPlan` of a parsed hosts file ``where`` for nodes ``0..nodes``."""
    for key in data:
        if key not in TOP_KEYS:
            raise PredsyncError(
                f"{where}: unknown key {key!r} (expected hosts, placement, test_hosts)"
            )
    raw = data.get("hosts")
    if not isinstance(raw, list) or not raw or not all(isinstance(h, Mapping) for h in raw):
        raise PredsyncError(f"{where}: expected [[hosts]] tables (name, address, command)")
    hosts: list[Host] = []
    for n, t in enumerate(raw):
        at = f"{where}: hosts[{n}]"
        for key in t:
            if key not in HOST_KEYS:
                raise PredsyncError(f"{at}: unknown key {key!r} (expected {', '.join(HOST_KEYS)})")
        name = _str(t.get("name"), f"{at}.name")
        if any(h.name == name for h in hosts):
            raise PredsyncError(f"{at}.name: {name!r} names two hosts")
        address = _str(t.get("address"), f"{at}.address")
        try:
            ipaddress.ip_address(address)
        except ValueError:
            raise PredsyncError(
                f"{at}.address: expected an IP address such as 10.231.0.1, got {address!r}"
            ) from None
        command = _str(t.get("command", "{cmd}"), f"{at}.command")
        if "{cmd}" not in command:
            raise PredsyncError(
                f"{at}.command: expected {{cmd}} (the node's command line) in {command!r}"
            )
        try:
            shlex.split(command)
        except ValueError as exc:
            raise PredsyncError(f"{at}.command: {exc} in {command!r}") from None
        python = t.get("python")
        hosts.append(
            Host(name, address, command, None if python is None else _str(python, f"{at}.python"))
        )
    index = {h.name: n for n, h in enumerate(hosts)}

    def host(value: Any, at: str) -> int:
        if value not in index:
            raise PredsyncError(f"{at}: no host named {value!r} (hosts: {', '.join(index)})")
        return index[value]

    place = data.get("placement", {})
    if not isinstance(place, Mapping):
        raise PredsyncError(f'{where}: placement: expected a table of node = "host"')
    placement: dict[int, int] = {}
    rest = [0]
    for key, value in place.items():
        at = f"{where}: placement.{key}"
        if key == "rest":
            if not isinstance(value, list) or not value:
                raise PredsyncError(f"{at}: expected a list of host names")
            rest = [host(v, at) for v in value]
            continue
        try:
            node = int(key)
        except ValueError:
            raise PredsyncError(
                f"{at}: expected a node number (0: the exosystem) or rest"
            ) from None
        if not 0 <= node <= nodes:
            raise PredsyncError(f"{at}: no node {node} in the scenario (nodes 0..{nodes})")
        placement[node] = host(value, at)
    unnamed = [n for n in range(nodes + 1) if n not in placement]
    for m, n in enumerate(unnamed):
        placement[n] = rest[m % len(rest)]
    test = data.get("test_hosts", {})
    return HostPlan(
        tuple(hosts),
        tuple(placement[n] for n in range(nodes + 1)),
        where,
        dict(test) if isinstance(test, Mapping) else {},
    )


def read_hosts_file(path: str | Path, option: str = "--hosts") -> dict[str, Any]:
    """The parsed TOML of a hosts file given as ``option`` (one-line errors)."""
    import tomllib

    p = Path(path)
    if not p.is_file():
        raise PredsyncError(f"{option}: {path} is not a file")
    try:
        return tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PredsyncError(f"{path}: not a TOML file ({' '.join(str(exc).split())})") from None


def load_hosts(path: str | Path, nodes: int) -> HostPlan:
    """The hosts file ``path`` for nodes ``0..nodes``."""
    return parse_hosts(read_hosts_file(path), str(path), nodes)


def hosts_toml(
    hosts: list[Host], placement: Mapping[str, Any], test_hosts: Mapping[str, Any] | None = None
) -> str:
    """The text of a hosts file (:func:`load_hosts` reads it back).

    >>> text = hosts_toml([Host("h1", "10.0.0.1")], {"0": "h1"})
    >>> parse_hosts(__import__("tomllib").loads(text), "t", 2).describe()
    'h1 10.0.0.1 (nodes 0..2)'
    """
    q = json.dumps
    lines = []
    for h in hosts:
        lines += ["[[hosts]]", f"name = {q(h.name)}", f"address = {q(h.address)}"]
        lines.append(f"command = {q(h.command)}")
        if h.python is not None:
            lines.append(f"python = {q(h.python)}")
        lines.append("")
    lines.append("[placement]")
    for key, value in placement.items():
        lines.append(f"{q(str(key))} = {q(value)}")
    if test_hosts:
        lines += ["", "[test_hosts]"]
        lines += [f"{k} = {q(v)}" for k, v in test_hosts.items()]
    return "\n".join(lines) + "\n"
