"""The fuzz suite: every input either works or is refused with one line naming the field.

Four sources of input, each asserting for every example: success, or a
:class:`~predsync.core.errors.PredsyncError` (exit 2 through the CLI) whose message is a single
line that names a field, within a time bound, under a memory bound (``RLIMIT_AS`` of this
process is lowered to its current size plus 2 GiB while the suite runs, so a runaway
allocation fails the test instead of the machine):

1. well-formed scenarios drawn by hypothesis (random sizes, matrices, DAGs, delays,
   protocols), loaded from TOML and *simulated*: a run that succeeds has finite metrics
   (never ``ISE nan`` as success);
2. ill-formed scenarios: a well-formed one with keys removed, values replaced by junk
   (integers of hundreds of digits, inf, nan, strings, nested lists, tables), unknown
   keys added;
3. byte-level truncations and mutations of the shipped files in ``scenarios/`` (loaded)
   and ``studies/`` (through the public ``predsync.studies.load_study``);
4. a handful of those mutated files through ``predsync analyze`` in fresh processes with
   an address-space limit and a timeout.

At the end of the session a summary line per source gives the inputs tried and their
outcomes (``pytest_terminal_summary``, printed whatever ``-r`` says); the slow marker runs
ten times as many examples.
"""

from __future__ import annotations

import collections
import math
import os
import random
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predsync.core.errors import PredsyncError, ScenarioError
from predsync.scenario.files import load_scenario, loads_scenario
from predsync.simulation.prepared import prepare

ROOT = Path(__file__).resolve().parents[1]
SCENARIO_FILES = sorted((ROOT / "scenarios").glob("*.toml"))
STUDY_FILES = sorted((ROOT / "studies").glob("*.toml"))
#: seconds one input may take (loading, designing and a run of at most 60 steps)
TIME_BOUND = 30.0

# --------------------------------------------------------------------------- the summary

COUNTS: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)


class _Summary:
    """Writes the fuzz counts at the end of the session (a plugin registered by the fixture)."""

    def pytest_terminal_summary(self, terminalreporter):
        if not COUNTS:
            return
        terminalreporter.write_sep("-", "predsync fuzz suite: inputs tried and outcomes")
        for source in sorted(COUNTS):
            c = COUNTS[source]
            parts = ", ".join(f"{k} {v}" for k, v in sorted(c.items(), key=lambda kv: -kv[1]))
            terminalreporter.write_line(f"{source}: {sum(c.values())} inputs: {parts}")


@pytest.fixture(scope="module", autouse=True)
def _fuzz_bounds(request):
    """Register the summary; bound this process's address space while the suite runs."""
    pm = request.config.pluginmanager
    if not pm.has_plugin("predsync-fuzz-summary"):
        pm.register(_Summary(), "predsync-fuzz-summary")
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/statm") as fh:
        vm = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    bound = vm + 2 * 2**30
    if hard != resource.RLIM_INFINITY:
        bound = min(bound, hard)
    resource.setrlimit(resource.RLIMIT_AS, (bound, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# a field path as the messages give it: "agents[2].B", "edges[0] (0 -> 1)", "protocol.beta",
# "top level", "malformed TOML", ...
FIELD = re.compile(
    r"^(?P<src>[^:]+): (top level|version|name|steps|dt|rounding|duration|exosystem(\.(S|F|v0))?"
    r"|network(\.\w+)?"
    r"|agents(\[\d+\](\.\w+)?)?|edges(\[\d+\]( \(-?\d+ -> -?\d+\))?(\.\w+)?)?"
    r"|protocol(\.\w+)?|malformed TOML|expected UTF-8|[\w.\[\]]+: nested \d+ levels deep"
    r"|simulation|memory|windows)\b"
)


def _check_refusal(exc: PredsyncError, source: str) -> str:
    """A refusal is one line, starts with the source and names a field; returns its class."""
    msg = str(exc)
    assert "\n" not in msg and "Traceback" not in msg, msg
    assert msg.startswith(f"{source}: "), msg
    assert FIELD.match(msg), msg
    return type(exc).__name__


def _timed(source: str, fn):
    """Run ``fn`` (returns an outcome label), count the outcome, bound the time."""
    t0 = time.perf_counter()
    try:
        outcome = fn()
    except PredsyncError as exc:
        outcome = f"refused ({_check_refusal(exc, getattr(exc, 'source', None) or SRC)})"
    elapsed = time.perf_counter() - t0
    COUNTS[source][outcome] += 1
    assert elapsed < TIME_BOUND, f"{source}: one input took {elapsed:.1f} s"


SRC = "fuzz.toml"

# --------------------------------------------------------------------------- scenarios

small = st.floats(-3.0, 3.0, allow_subnormal=False) | st.integers(-3, 3)


@st.composite
def scenario_dicts(draw) -> dict:
    """A well-formed scenario as the dict a TOML file holds (small sizes, a random DAG).

    Matrix entries are mostly generic (a drawn seed of numpy's generator: such agents are
    stabilizable and their regulator equations solvable, so the run is reached), sometimes
    hypothesis's own small numbers (zeros, integers: the degenerate cases).
    """
    import numpy as np

    generic = draw(st.integers(0, 4)) > 0
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))

    def _mat(draw, r, c):
        if generic:
            return rng.uniform(-2.0, 2.0, (r, c)).round(6).tolist()
        return [[draw(small) for _ in range(c)] for _ in range(r)]

    q, p, N = draw(st.integers(1, 3)), draw(st.integers(1, 2)), draw(st.integers(1, 4))
    agents = []
    for _ in range(N):
        # m = p inputs: the regulator equations (Assumption 3) generically have one solution
        n, m = draw(st.integers(1, 3)), p
        ag = {"A": _mat(draw, n, n), "B": _mat(draw, n, m), "C": _mat(draw, p, n)}
        if draw(st.booleans()):
            ag["x0"] = [draw(small) for _ in range(n)]
        if draw(st.booleans()):
            ag["xi0"] = [draw(small) for _ in range(q)]
        agents.append(ag)
    edges = []
    for i in range(1, N + 1):
        for j in sorted(draw(st.sets(st.integers(0, i - 1), min_size=1, max_size=3))):
            e = {"from": j, "to": i, "delay": draw(st.integers(1, 8))}
            if draw(st.booleans()):
                e["weight"] = draw(st.floats(0.1, 3.0))
            edges.append(e)
    protocol = {
        "controller": draw(st.sampled_from(["state", "output"])),
        "gain_method": draw(st.sampled_from(["lqr", "place"])),
    }
    if draw(st.booleans()):
        protocol["beta"] = draw(st.floats(0.01, 1.0))
    if generic:  # a rotation (|eigenvalues| = 1, the paper's kind of exosystem) or a scalar
        theta = rng.uniform(0, np.pi)
        R = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
        S = np.eye(q)
        S[: min(q, 2), : min(q, 2)] = R[: min(q, 2), : min(q, 2)] if q >= 2 else [[1.0]]
        S = S.tolist()
    else:
        S = _mat(draw, q, q)
    return {
        "version": 1,
        "name": "fuzz",
        "steps": draw(st.integers(1, 60)),
        "exosystem": {"S": S, "F": _mat(draw, p, q), "v0": _mat(draw, 1, q)[0]},
        "agents": agents,
        "edges": draw(st.permutations(edges)),
        "protocol": protocol,
    }


def _run_scenario(text: str) -> str:
    from predsync.simulation.resources import estimate_run
    from predsync.simulation.simulate import simulate

    sc = loads_scenario(text, source=SRC)
    steps = min(sc.steps, 60)
    for method in ("exact", "uncompensated"):
        if (
            estimate_run(prepare(sc, steps), method, sc.protocol.controller, "reference").work
            > 10**6
        ):
            return "loaded (run too long for the fuzz bound)"
    try:
        res = simulate(sc, method="exact", steps=steps, max_memory="512M")
        other = simulate(sc, method="uncompensated", steps=steps, max_memory="512M")
    except PredsyncError as exc:
        raise type(exc)(f"{SRC}: {exc}") from None
    for r in (res, other):  # success means finite numbers, never ISE nan
        m = r.metrics()
        assert all(math.isfinite(v) for k, v in m.items() if k != "settling_step"), m
    return "ran"


def _settings(n: int, *, fixed: bool = True):
    """``fixed``: the same examples every run (``make test``: counts one can quote);
    the slow runs draw new ones each time."""
    return settings(
        max_examples=n,
        deadline=None,
        database=None,
        derandomize=fixed,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


def _fuzz_well_formed(d: dict) -> None:
    _timed("well-formed scenarios (load, design, run)", lambda: _run_scenario(tomli_w.dumps(d)))


#: a random model may have a transmission zero near an eigenvalue of S: warned, as it should be
ILL_POSED_EXPECTED = "ignore::predsync.theory.wellposed.IllPosedWarning"


@pytest.mark.filterwarnings(ILL_POSED_EXPECTED)
@_settings(40)
@given(scenario_dicts())
def test_well_formed_scenarios_run_or_are_refused_in_one_line(d):
    _fuzz_well_formed(d)


@pytest.mark.slow
@pytest.mark.filterwarnings(ILL_POSED_EXPECTED)
@_settings(400, fixed=False)
@given(scenario_dicts())
def test_well_formed_scenarios_many(d):
    _fuzz_well_formed(d)


# junk values: what a careless or hostile file puts where a number or table belongs
junk = st.recursive(
    st.one_of(
        st.integers(-(10**400), 10**400),
        st.integers(2**62, 2**64),
        st.sampled_from([0, -1, 1, 2**63 - 1, 10**18, 10**6 + 1, 10**9 + 1]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([1e308, -1e308, 1e13, 5e-324]),
        st.text(max_size=8),
        st.booleans(),
    ),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=12,
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*prefix, i))


def _mutate(d: dict, data) -> dict:
    import copy

    d = copy.deepcopy(d)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p in _paths(d) if p]
        path = data.draw(st.sampled_from(paths))
        parent = d
        for key in path[:-1]:
            parent = parent[key]
        kind = data.draw(st.sampled_from(["replace", "replace", "delete", "unknown-key", "deep"]))
        if kind == "delete":
            del parent[path[-1]]
        elif kind == "unknown-key" and isinstance(parent, dict):
            parent[data.draw(st.text(min_size=1, max_size=8))] = data.draw(junk)
        elif kind == "deep":
            depth = data.draw(st.integers(30, 400))
            value: object = data.draw(small)
            for _ in range(depth):
                value = [value]
            parent[path[-1]] = value
        else:
            parent[path[-1]] = data.draw(junk)
    return d


def _fuzz_ill_formed(d: dict, data) -> None:
    bad = _mutate(d, data)
    try:
        text = tomli_w.dumps(bad)
    except (TypeError, ValueError, RecursionError):
        COUNTS["ill-formed scenarios (load, design, run)"]["not TOML (skipped)"] += 1
        return
    _timed("ill-formed scenarios (load, design, run)", lambda: _run_scenario(text))


@_settings(120)
@given(scenario_dicts(), st.data())
def test_ill_formed_scenarios_are_refused_in_one_line_naming_the_field(d, data):
    _fuzz_ill_formed(d, data)


@pytest.mark.slow
@_settings(1500, fixed=False)
@given(scenario_dicts(), st.data())
def test_ill_formed_scenarios_many(d, data):
    _fuzz_ill_formed(d, data)


def test_a_replaced_required_value_is_named(tmp_path):
    """The refusal names the field that was broken (a check that cannot pass by accident)."""
    base = {
        "exosystem": {"S": [[1.0]], "F": [[-1.0]], "v0": [1.0]},
        "agents": [{"A": [[0.5]], "B": [[1.0]], "C": [[1.0]]}],
        "edges": [{"from": 0, "to": 1, "delay": 2}],
        "protocol": {"beta": 0.5},
    }
    leaves = {
        ("exosystem", "S"): "exosystem.S",
        ("exosystem", "v0"): "exosystem.v0",
        ("agents", 0, "A"): "agents[1].A",
        ("agents", 0, "C"): "agents[1].C",
        ("edges", 0, "delay"): "edges[0].delay",
        ("edges", 0, "from"): "edges[0].from",
        ("protocol", "beta"): "protocol.beta",
    }
    import copy

    rng = random.Random(14)
    values = ["x", True, 10**400, -(10**30), float("inf"), [[[]]], {"a": 1}, 1e300]
    for path, field in leaves.items():
        for value in rng.sample(values, 5):
            d = copy.deepcopy(base)
            parent = d
            for key in path[:-1]:
                parent = parent[key]
            parent[path[-1]] = value
            with pytest.raises(PredsyncError) as info:
                loads_scenario(tomli_w.dumps(d), source=SRC)
            msg = str(info.value)
            assert msg.startswith(f"{SRC}: {field}") and "\n" not in msg, (path, value, msg)
            COUNTS["replaced required values"][f"named {field.split('.')[0]}"] += 1


# --------------------------------------------------------------------------- bytes


def _byte_mutation(blob: bytes, rng: random.Random) -> bytes:
    b = bytearray(blob)
    op = rng.randrange(6)
    if op == 0:  # truncation
        return bytes(b[: rng.randrange(len(b))])
    if op == 1:  # flipped bytes
        for _ in range(rng.randint(1, 6)):
            b[rng.randrange(len(b))] = rng.randrange(256)
    elif op == 2:  # inserted TOML-ish characters
        i = rng.randrange(len(b))
        b[i:i] = bytes(rng.choice(b'0123456789[]{}=.,"e-+#\n ') for _ in range(rng.randint(1, 12)))
    elif op == 3:  # a deleted range
        i = rng.randrange(len(b))
        del b[i : i + rng.randint(1, 60)]
    elif op == 4:  # a digit run made long: numbers of hundreds of digits, huge delays
        digits = [m.start() for m in re.finditer(rb"\d", bytes(b))]
        i = rng.choice(digits)
        b[i:i] = bytes(rng.choice(b"0123456789") for _ in range(rng.choice([3, 7, 19, 400])))
    else:  # a duplicated line
        lines = bytes(b).split(b"\n")
        k = rng.randrange(len(lines))
        lines.insert(k, lines[k])
        return b"\n".join(lines)
    return bytes(b)


def _mutated_files(n: int, files: list[Path], seed: int) -> list[tuple[str, bytes]]:
    rng = random.Random(seed)
    blobs = [(f.name, f.read_bytes()) for f in files]
    out = []
    for _ in range(n):
        name, blob = rng.choice(blobs)
        out.append((name, _byte_mutation(blob, rng)))
    return out


def _fuzz_bytes(cases, tmp_path, kind: str) -> None:
    """Load every mutated file (``kind``: ``scenario`` or ``study``); count the outcomes."""
    from predsync.studies import load_study

    loader, source = (
        (load_scenario, "mutated bytes of scenarios/*.toml (load)")
        if kind == "scenario"
        else (load_study, "mutated bytes of studies/*.toml (load_study)")
    )
    for k, (name, blob) in enumerate(cases):
        path = tmp_path / f"m{k}-{name}"
        path.write_bytes(blob)

        def load(path=path):
            try:
                loader(path)
            except PredsyncError as exc:
                if kind == "scenario":
                    _check_refusal(exc, str(path))
                else:  # the study loader's own contract: one line
                    assert "\n" not in str(exc) and "Traceback" not in str(exc), str(exc)
                return f"refused ({type(exc).__name__})"
            return "loaded"

        _timed(source, load)


def test_mutated_scenario_files_load_or_are_refused(tmp_path):
    _fuzz_bytes(_mutated_files(200, SCENARIO_FILES, seed=14), tmp_path, "scenario")


def test_mutated_study_files_load_or_are_refused(tmp_path):
    _fuzz_bytes(_mutated_files(60, STUDY_FILES, seed=14), tmp_path, "study")


@pytest.mark.slow
def test_mutated_files_many(tmp_path):
    _fuzz_bytes(_mutated_files(3000, SCENARIO_FILES, seed=1414), tmp_path, "scenario")
    _fuzz_bytes(_mutated_files(600, STUDY_FILES, seed=1414), tmp_path, "study")


def test_every_truncation_of_the_paper_example_is_handled(tmp_path):
    """Truncated at every line end and inside every tenth line: never a traceback."""
    blob = SCENARIO_FILES[0].read_bytes()
    cuts = sorted({m.end() for m in re.finditer(rb"\n", blob)} | set(range(0, len(blob), 97)))
    _fuzz_bytes([("cut.toml", blob[:c]) for c in cuts], tmp_path, "scenario")


# --------------------------------------------------------------------------- fresh processes


def _limit_memory():
    resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, resource.RLIM_INFINITY))


def test_mutated_files_through_the_cli_in_fresh_processes(tmp_path):
    cases = _mutated_files(6, SCENARIO_FILES, seed=2026)
    cases.append(("deep.toml", b"a = " + b"[" * 100_000 + b"]" * 100_000))
    cases.append(("bom.toml", b"\xef\xbb\xbf" + SCENARIO_FILES[0].read_bytes()))
    for k, (name, blob) in enumerate(cases):
        path = tmp_path / f"c{k}-{name}"
        path.write_bytes(blob)
        t0 = time.perf_counter()
        res = subprocess.run(
            [sys.executable, "-m", "predsync", "analyze", str(path)],
            capture_output=True, text=True, timeout=120, preexec_fn=_limit_memory,
            env=dict(os.environ, PYTHONDONTWRITEBYTECODE="1"),
        )  # fmt: skip
        elapsed = time.perf_counter() - t0
        assert res.returncode in (0, 2), res.stderr[-2000:]
        assert "Traceback" not in res.stderr and "MemoryError" not in res.stderr
        if res.returncode == 2:
            lines = res.stderr.splitlines()
            assert len(lines) == 1 and lines[0].startswith(f"predsync: error: {path}: "), lines
        assert path.read_bytes() == blob  # the input is never touched
        outcome = "exit 0" if res.returncode == 0 else "exit 2 (one line)"
        COUNTS["mutated files through `predsync analyze` (3 GiB, 120 s)"][outcome] += 1
        assert elapsed < 120


@pytest.mark.parametrize("key", ["agents", "edges"])
def test_a_number_where_the_tables_go_is_named(key):
    """The draw that once raised a TypeError: ``agents = 1`` (not ``[[agents]]`` tables)."""
    import re

    from predsync.scenario.builtin import paper_example
    from predsync.scenario.files import loads_scenario

    text = paper_example().to_toml()
    following = {"agents": r"\[\[edges\]\]", "edges": r"\[protocol\]"}[key]
    text = f"{key} = 1\n" + re.sub(rf"(?s)\[\[{key}\]\].*?(?={following})", "", text)
    with pytest.raises(ScenarioError, match=rf"^<string>: {key}: expected an array of tables"):
        loads_scenario(text)
