"""Every class of bad input, through the CLI in a fresh process: exit 2, one line, files kept.

The classes are those a hostile or careless user finds (sizes predsync cannot hold, numbers
float64 cannot represent, deeply nested TOML, runs that diverge, outputs that must not be
written, signals). For each case the test asserts the exit code, that stderr is a single
line naming the field (and no traceback), and that no file in the case's folder changed:
nothing half written, nothing overwritten, no temporary file left. The cases run
concurrently (each is a fresh ``python -m predsync``).
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = (ROOT / "scenarios" / "paper_example.toml").read_text()
IS_ROOT = os.geteuid() == 0


def _edit(old: str, new: str, text: str = PAPER) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def _unstable() -> str:
    """v(k) = 1.5^k; agent 2 tracks it with x_2 = 1000 v: x_2 overflows at k = 1734."""
    ag = "[[agents]]\nA = [[0.5]]\nB = [[1.0]]\nC = [[{c}]]\n"
    return (
        "steps = 2000\n[exosystem]\nS = [[1.5]]\nF = [[-1.0]]\nv0 = [1.0]\n"
        + ag.format(c="1.0")
        + ag.format(c="1e-3")
        + "[[edges]]\nfrom = 0\nto = 1\ndelay = 2\n[[edges]]\nfrom = 1\nto = 2\ndelay = 3\n"
        + "[protocol]\nbeta = 1.0\n"
    )


@dataclass
class Case:
    """One CLI invocation in its own folder; ``files`` are created there first."""

    argv: list[str]
    needle: str
    files: dict[str, str] = field(default_factory=dict)
    code: int = 2
    setup: str = ""  # fifo, device, dir, readonly-fs, tiny-fs, nobody
    #: False: a variant of a class already tried in a fresh process; run in this process
    fresh: bool = True


#: a small continuous-time scenario (docs/time.md): a lag tracking a continuous oscillator
CONT = (
    "dt = 0.1\nsteps = 30\n[exosystem]\ncontinuous = true\nS = [[0.0, 1.0], [-1.0, 0.0]]\n"
    "F = [[-1.0, 0.0]]\nv0 = [1.0, 0.0]\n[[agents]]\ncontinuous = true\n"
    "A = [[0.0, 1.0], [0.0, -2.0]]\nB = [[0.0], [2.0]]\nC = [[1.0, 0.0]]\n"
    "[[edges]]\nfrom = 0\nto = 1\ndelay_s = 0.3\n"
)
D4 = "delay = 4                        # tau_{0,1}"
D11 = "delay = 11                       # tau_{1,3}"
AG1 = "K = [[-0.0313, -0.9375, -0.5]]"
CASES: dict[str, Case] = {
    # --- time: sampling periods, delays in seconds, continuous models (docs/time.md) ---
    "delay-s-without-dt": Case(
        ["run", "s.toml"],
        "s.toml: edges[0].delay_s: a delay in seconds needs the sampling period dt",
        {
            "s.toml": _edit("dt = 0.1\n", "", CONT).replace(
                "continuous = true", "continuous = false"
            )
        },
    ),
    "dt-nan": Case(
        ["analyze", "s.toml"],
        "s.toml: dt: expected a sampling period in seconds, a number in (0, 86400], got nan",
        {"s.toml": _edit("dt = 0.1", "dt = nan", CONT)},
        fresh=False,
    ),
    "dt-inf": Case(
        ["run", "s.toml"],
        "s.toml: dt: expected a sampling period in seconds, a number in (0, 86400], got inf",
        {"s.toml": _edit("dt = 0.1", "dt = inf", CONT)},
        fresh=False,
    ),
    "dt-zero": Case(
        ["run", "s.toml"],
        "s.toml: dt: expected a sampling period in seconds, a number in (0, 86400], got 0",
        {"s.toml": _edit("dt = 0.1", "dt = 0", CONT)},
        fresh=False,
    ),
    "dt-negative": Case(
        ["run", "s.toml"],
        "s.toml: dt: expected a sampling period in seconds, a number in (0, 86400], got -0.01",
        {"s.toml": _edit("dt = 0.1", "dt = -0.01", CONT)},
        fresh=False,
    ),
    "dt-string": Case(
        ["run", "s.toml"],
        "s.toml: dt: expected a sampling period in seconds, a number in (0, 86400], got '10ms'",
        {"s.toml": _edit("dt = 0.1", 'dt = "10ms"', CONT)},
        fresh=False,
    ),
    "delay-s-not-a-multiple": Case(
        ["run", "s.toml"],
        "s.toml: edges[0].delay_s: 0.35 s is 3.5 sampling periods (dt = 0.1 s), not a whole "
        'number; expected a multiple of dt, or set rounding = "ceil" or "nearest" (edge 0 -> 1)',
        {"s.toml": _edit("delay_s = 0.3", "delay_s = 0.35", CONT)},
        fresh=False,
    ),
    "delay-s-below-one-period": Case(
        ["run", "s.toml"],
        "s.toml: edges[0].delay_s: 0.04 s is 0 steps after rounding (dt = 0.1 s); expected at "
        "least one sampling period",
        {"s.toml": _edit("delay_s = 0.3", 'delay_s = 0.04\nrounding = "nearest"', CONT)},
        fresh=False,
    ),
    "delay-and-delay-s": Case(
        ["analyze", "s.toml"],
        "s.toml: edges[0]: expected one of delay (steps) and delay_s (seconds), got both",
        {"s.toml": _edit("delay_s = 0.3", "delay_s = 0.3\ndelay = 3", CONT)},
        fresh=False,
    ),
    "continuous-without-dt": Case(
        ["run", "s.toml"],
        "s.toml: exosystem.continuous: a continuous-time exosystem needs the sampling period dt",
        {"s.toml": _edit("dt = 0.1\n", "", CONT).replace("delay_s = 0.3", "delay = 3")},
        fresh=False,
    ),
    "continuous-exosystem-unstable": Case(
        ["run", "s.toml"],
        "s.toml: exosystem.S: expected a marginally stable exosystem (continuous time: every "
        "eigenvalue of S with real part <= 0), got rho(expm(S dt)) = 1.01005",
        {"s.toml": _edit("S = [[0.0, 1.0], [-1.0, 0.0]]", "S = [[0.1, 1.0], [-1.0, 0.1]]", CONT)},
    ),
    "continuous-not-a-boolean": Case(
        ["run", "s.toml"],
        "s.toml: agents[1].continuous: expected true or false, got 1",
        {"s.toml": _edit("[[agents]]\ncontinuous = true", "[[agents]]\ncontinuous = 1", CONT)},
        fresh=False,
    ),
    "reference-map-shape": Case(
        ["run", "s.toml"],
        "s.toml: agents[1].F: expected shape 1x2 (p x q, like exosystem.F), got 1x3",
        {"s.toml": _edit("C = [[1.0, 0.0]]", "C = [[1.0, 0.0]]\nF = [[1.0, 0.0, 0.0]]", CONT)},
        fresh=False,
    ),
    "continuous-not-stabilizable": Case(
        ["run", "s.toml"],
        "s.toml: agents[1]: (A, B) is not stabilizable (PBH test; Assumption 2) (on its "
        "zero-order-hold discretization, dt = 0.1 s)",
        {"s.toml": _edit("B = [[0.0], [2.0]]", "B = [[0.0], [0.0]]", CONT)},
        fresh=False,
    ),
    "intersample-without-continuous": Case(
        ["run", "s.toml", "--intersample", "10"],
        "s.toml: intersample: expected a scenario with a sampling period dt and an agent given "
        "in continuous time",
        {"s.toml": PAPER},
        fresh=False,
    ),
    # --- sizes it cannot hold: refused at load or before allocating ---
    "delay-1e18-analyze": Case(
        ["analyze", "s.toml"],
        "s.toml: edges[0].delay: expected an integer in 1..1,000,000 (time steps), got "
        "1000000000000000000",
        {"s.toml": _edit(D4, "delay = 1000000000000000000")},
    ),
    "delay-2-63-run": Case(
        ["run", "s.toml"],
        "s.toml: edges[0].delay: expected an integer in 1..1,000,000",
        {"s.toml": _edit(D4, f"delay = {2**63 - 1}")},
        fresh=False,
    ),
    "steps-1e8-option": Case(
        ["run", "s.toml", "--steps", "100000000", "--max-memory", "8G"],
        "s.toml: memory: a run of K = 100,000,000 steps needs an estimated",
        {"s.toml": PAPER},
    ),
    "steps-1e9-file": Case(
        ["run", "s.toml", "--max-memory", "8G"],
        "s.toml: memory: a run of K = 1,000,000,000 steps needs an estimated",
        {"s.toml": _edit("steps = 300 ", "steps = 1000000000 ")},
    ),
    "steps-1e9-float": Case(
        ["run", "s.toml"],
        "s.toml: steps: expected an integer in 1..1,000,000,000, got the non-integer",
        {"s.toml": _edit("steps = 300 ", "steps = 1e9 ")},
        fresh=False,
    ),
    "delay-5000-batched": Case(
        ["run", "s.toml", "--engine", "batched", "--max-memory", "300M"],
        "memory: the batched engine needs an estimated",
        {"s.toml": _edit(D11, "delay = 5000")},
    ),
    "delay-5000-auto": Case(
        ["run", "s.toml", "--max-memory", "300M", "--steps", "40"],
        "predsync run: engine reference: the batched engine would need an estimated",
        {"s.toml": _edit(D11, "delay = 5000")},
        code=0,
    ),
    # --- numbers it cannot represent ---
    "huge-int-matrix": Case(
        ["run", "s.toml"],
        "s.toml: agents[1].K: row 1, column 1: expected a finite number, got an integer of "
        "400 digits",
        {"s.toml": _edit(AG1, "K = [[1" + "0" * 399 + ", -0.9375, -0.5]]")},
    ),
    "huge-int-weight": Case(
        ["analyze", "s.toml"],
        "s.toml: edges[0].weight: expected a number in (0, 1e12], got an integer of 401 digits",
        {"s.toml": _edit(D4 + "\nweight = 1.0", "delay = 4\nweight = 1" + "0" * 400)},
        fresh=False,
    ),
    "huge-int-beta": Case(
        ["run", "s.toml"],
        "s.toml: protocol.beta: expected a number in [-1e12, 1e12], got an integer of 500 digits",
        {"s.toml": _edit("beta = 0.25", "beta = " + "9" * 500)},
        fresh=False,
    ),
    "huge-int-x0": Case(
        ["run", "s.toml"],
        "s.toml: agents[1].x0: entry 3: expected a finite number, got an integer of 350 digits",
        {"s.toml": _edit(AG1, AG1 + "\nx0 = [0, 0, -" + "7" * 350 + "]")},
        fresh=False,
    ),
    "v0-1e308": Case(
        ["run", "s.toml"],
        "s.toml: exosystem.v0: entry 1: expected a number of magnitude <= 1e12, got 1e+308",
        {"s.toml": _edit("v0 = [1.0, 0.0]", "v0 = [1e308, 0.0]")},
    ),
    "F-1e308": Case(
        ["run", "s.toml"],
        "s.toml: exosystem.F: row 1, column 1: expected a number of magnitude <= 1e12",
        {"s.toml": _edit("F = [[0.0, -1.0]]", "F = [[1e308, -1e308]]")},
        fresh=False,
    ),
    # --- TOML it cannot parse safely; a byte-order mark is fine ---
    "deep-nesting": Case(
        ["run", "s.toml"],
        "s.toml: malformed TOML: arrays or tables nested too deeply (expected at most 32",
        {"s.toml": PAPER + "\nx = " + "[" * 10_000 + "]" * 10_000 + "\n"},
    ),
    "bom": Case(["analyze", "s.toml"], "", {"s.toml": "\ufeff" + PAPER}, code=0),
    # --- wrong answers reported as success: a diverging run ---
    "diverging-run": Case(
        ["run", "u.toml"],
        "u.toml: simulation: x_2(1734) of agent 2 is not finite (float64 overflow)",
        {"u.toml": _unstable()},
    ),
    "diverging-run-reference": Case(
        ["run", "u.toml", "--engine", "reference", "--method", "delay-free"],
        "u.toml: simulation: x_2(1734) of agent 2 is not finite (float64 overflow)",
        {"u.toml": _unstable()},
        fresh=False,
    ),
    "design-error-prefix": Case(
        ["run", "s.toml"],
        "s.toml: agents[1].K: expected A + B K Schur",
        {"s.toml": _edit(AG1, "K = [[30.0, 30.0, 30.0]]")},
    ),
    # --- files it must not touch ---
    "out-is-the-input": Case(
        ["run", "s.toml", "--out", "s.toml"],
        "--out: s.toml is the scenario file, an input of this command; refusing to overwrite",
        {"s.toml": PAPER},
    ),
    "csv-beside-is-the-input": Case(
        ["run", "s.csv", "--out", "s.nc"],
        "is the scenario file, an input of this command",
        {"s.csv": PAPER},
        fresh=False,
    ),
    "two-outputs-one-path": Case(
        ["run", "s.toml", "--out", "a.nc", "--csv", "a.nc"],
        "--csv: a.nc is also the path of --out; expected a different path for each output",
        {"s.toml": PAPER},
    ),
    "out-is-a-fifo": Case(
        ["run", "s.toml", "--csv", "pipe"],
        "--csv: pipe is a FIFO (named pipe), not a regular file",
        {"s.toml": PAPER},
        setup="fifo",
    ),
    "out-is-a-device": Case(
        ["run", "s.toml", "--out", "full"],
        "--out: full is a character device, not a regular file",
        {"s.toml": PAPER},
        setup="device",
    ),
    "out-is-a-directory": Case(
        ["run", "s.toml", "--out", "adir"],
        "--out: adir is a directory, not a regular file",
        {"s.toml": PAPER},
        setup="dir",
    ),
    "out-under-proc": Case(
        ["run", "s.toml", "--out", "/proc/forbidden/x.nc"],
        "--out: cannot write /proc/forbidden/x.nc",
        {"s.toml": PAPER},
    ),
    "out-parent-is-a-file": Case(
        ["run", "s.toml", "--csv", "s.toml/x.csv"],
        "--csv: cannot write s.toml/x.csv: s.toml is not a folder",
        {"s.toml": PAPER},
    ),
    "out-read-only-fs": Case(
        ["run", "s.toml", "--csv", "ro/x.csv"],
        "--csv: cannot write ro/x.csv: read-only file system",
        {"s.toml": PAPER},
        setup="readonly-fs",
    ),
    "out-disk-full": Case(
        ["run", "s.toml", "--csv", "tiny/x.csv"],
        "tiny/x.csv: cannot write (No space left on device)",
        {"s.toml": PAPER},
        setup="tiny-fs",
    ),
    "out-no-permission": Case(
        ["run", "s.toml", "--csv", "locked/x.csv"],
        "--csv: cannot write locked/x.csv: Permission denied",
        {"s.toml": PAPER},
        setup="nobody",
    ),
    "make-acyclic-onto-input": Case(
        ["analyze", "s.toml", "--make-acyclic", "--out", "s.toml"],
        "--out: s.toml is the scenario file, an input of this command",
        {"s.toml": PAPER},
    ),
    "reproduce-out-is-a-file": Case(
        ["reproduce", "paper", "--out", "s.toml"],
        "--out: expected a directory, but s.toml is a file",
        {"s.toml": PAPER},
    ),
    "reproduce-out-is-a-device": Case(
        ["reproduce", "paper", "--out", "/dev/null"],
        "--out: expected a directory, but /dev/null is a character device",
        fresh=False,
    ),
    # --- options ---
    "max-memory-garbage": Case(
        ["run", "s.toml", "--max-memory", "lots"],
        "argument --max-memory: expected a size such as 4G",
        {"s.toml": PAPER},
        fresh=False,
    ),
    "record-garbage": Case(
        ["run", "s.toml", "--record", "xi"],
        "record: expected some of outputs, states, observers, predictions, all",
        {"s.toml": PAPER},
    ),
}


def _snapshot(folder: Path) -> dict[str, tuple]:
    out = {}
    for p in sorted(folder.rglob("*")):
        st = p.lstat()
        digest = hashlib.sha256(p.read_bytes()).hexdigest() if stat.S_ISREG(st.st_mode) else ""
        out[str(p.relative_to(folder))] = (stat.S_IFMT(st.st_mode), st.st_mode & 0o777, digest)
    return out


def _mount(target: Path, options: str) -> bool:
    target.mkdir()
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)], capture_output=True
    )
    return res.returncode == 0


def _prepare(name: str, case: Case, base: Path) -> tuple[Path, dict, str | None]:
    folder = base / name
    folder.mkdir()
    for fname, text in case.files.items():
        (folder / fname).write_text(text, encoding="utf-8")
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", MPLCONFIGDIR=str(base / "mpl"))
    skip = None
    if case.setup == "fifo":
        os.mkfifo(folder / "pipe")
    elif case.setup == "device":
        if not IS_ROOT:
            skip = "creating a device node needs root"
        else:  # our own copy of /dev/full (c 1 7): never the real one
            os.mknod(folder / "full", 0o666 | stat.S_IFCHR, os.makedev(1, 7))
    elif case.setup == "dir":
        (folder / "adir").mkdir()
    elif case.setup in ("readonly-fs", "tiny-fs"):
        where, opts = ("ro", "ro,size=64k") if case.setup == "readonly-fs" else ("tiny", "size=32k")
        if not (IS_ROOT and _mount(folder / where, opts)):
            skip = "mounting a tmpfs needs root"
    elif case.setup == "nobody":
        if not IS_ROOT:
            skip = "runs as the user nobody, which needs root"
        else:
            (folder / "locked").mkdir(mode=0o755)
            os.chmod(folder, 0o755)
            os.chmod(folder / "s.toml", 0o644)
    return folder, env, skip


#: the CLI as the user nobody: the interpreter may live where nobody cannot read (/root),
#: so the process first runs the command once as root without output files (every module
#: the command needs is then imported), then gives up root and runs it as asked
_AS_NOBODY = (
    "import os, sys, locale; from predsync.cli import main; "
    "main([a for a in sys.argv[1:] if not a.startswith('--csv') and '/' not in a]"
    " + ['--quiet', '--steps', '2']); "
    "os.setgroups([]); os.setgid(65534); os.setuid(65534); "
    "sys.exit(main(sys.argv[1:]))"
)


def _run(name: str, case: Case, base: Path, here=None) -> dict:
    """Run ``case`` in a fresh process (``here``: in this process, ``(monkeypatch, capsys)``)."""
    try:
        folder, env, skip = _prepare(name, case, base)
        if skip:
            return {"skip": skip}
        before = _snapshot(folder)
        if here is not None:
            res = _main_here(case.argv, folder, *here)
        else:
            head = ["-c", _AS_NOBODY] if case.setup == "nobody" else ["-m", "predsync"]
            res = subprocess.run(
                [sys.executable, *head, *case.argv],
                cwd=folder, env=env, capture_output=True, text=True, timeout=300,
            )  # fmt: skip
        after = _snapshot(folder)
    except Exception as exc:  # reported by the case's test, not by the fixture
        return {"error": f"{type(exc).__name__}: {exc}"}
    return {"res": res, "before": before, "after": after, "folder": folder}


def _main_here(argv, folder, monkeypatch, capsys) -> subprocess.CompletedProcess:
    from predsync.cli import main

    monkeypatch.chdir(folder)
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(argv, code, out, err)


@pytest.fixture(scope="module")
def results():
    base = Path(tempfile.mkdtemp(prefix="predsync-hardening-"))
    os.chmod(base, 0o755)  # the "nobody" case must reach its folder
    (base / "mpl").mkdir(mode=0o777)
    os.chmod(base / "mpl", 0o777)
    try:
        with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
            futs = {n: pool.submit(_run, n, c, base) for n, c in CASES.items() if c.fresh}
            yield {n: f.result() for n, f in futs.items()}
    finally:
        for mnt in list(base.glob("*/ro")) + list(base.glob("*/tiny")):
            subprocess.run(["umount", str(mnt)], capture_output=True)
        shutil.rmtree(base, ignore_errors=True)


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_through_the_cli(name, results, tmp_path, monkeypatch, capsys):
    case = CASES[name]
    r = results[name] if case.fresh else _run(name, case, tmp_path, (monkeypatch, capsys))
    if "skip" in r:
        pytest.skip(r["skip"])
    assert "error" not in r, r.get("error")
    res = r["res"]
    lines = res.stderr.splitlines()
    assert res.returncode == case.code, res.stderr[-3000:]
    assert "Traceback" not in res.stderr
    if case.code == 2:
        assert len(lines) == 1, res.stderr[-3000:]
        assert re.match(r"predsync( \w+)?: error: ", lines[0]), lines[0]
        assert case.needle in lines[0], lines[0]
        assert res.stdout == ""
    else:
        # at most a note and progress lines, each one line starting with predsync
        assert all(line.startswith("predsync") for line in lines), res.stderr
        assert case.needle in res.stderr
    # nothing written, nothing overwritten, no temporary file left behind
    assert r["after"] == r["before"], (set(r["after"]) ^ set(r["before"]), r["after"])


def test_auto_engine_is_recorded_in_the_summary(results):
    r = results["delay-5000-auto"]
    assert "engine reference" in r["res"].stdout


def _paper_toml(tmp_path: Path) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(PAPER)
    return p


SIGNALS = [(signal.SIGTERM, 143, "terminated (SIGTERM)"), (signal.SIGINT, 130, "interrupted")]


@pytest.mark.parametrize(("sig", "code", "word"), SIGNALS)
def test_a_signal_mid_run_exits_cleanly_and_writes_nothing(tmp_path, sig, code, word):
    _paper_toml(tmp_path)
    before = _snapshot(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "predsync", "run", "s.toml", "--steps", "2000000",
         "--record", "outputs", "--out", "run.nc"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # not inherited SIG_IGN
    )  # fmt: skip
    # stderr is a pipe: progress comes as plain lines (no bar); the first says the run is on
    first = proc.stderr.readline()
    assert first.startswith("predsync: paper-example exact batched: step "), first
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert err.splitlines()[-1] == f"predsync: {word}" and "Traceback" not in err
    assert all(line.startswith("predsync: ") for line in err.splitlines())
    assert _snapshot(tmp_path) == before  # no run.nc, no run.csv, no temporary file
