"""The CLI's own contract: usage errors and input errors are one line, exit code 2."""

from __future__ import annotations

import pytest

from predsync.cli import main

BAD_USAGE = [
    (["run", "scenarios/paper_example.toml", "--steps", "0"], "argument --steps"),
    (["run", "scenarios/paper_example.toml", "--method", "magic"], "argument --method"),
    (["bench", "--agents", "x"], "argument --agents"),
    (["bench", "--delays", "5:2"], "argument --delays"),
    (["bench", "--profile", "--samples", "0"], "argument --samples"),
    (["bench", "--profile", "--in-degree", "0.5"], "argument --in-degree: expected a number >= 1"),
    (["bench", "--in-degree", "nan"], "argument --in-degree"),
    (["generate", "layered", "--in-degree", "x", "--out", "x.toml"], "argument --in-degree"),
    (["generate", "layered", "--in-degree", "0.5", "--out", "x.toml"], "expected a number >= 1"),
    (["generate", "layered", "--agents", "10", "--n", "3:1", "--out", "x.toml"], "argument --n"),
    (["nosuch"], "invalid choice"),
    (["run"], "SCENARIO"),
]


@pytest.mark.parametrize(("argv", "needle"), BAD_USAGE)
def test_usage_errors_are_one_line_exit_2(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err


def test_input_errors_are_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\nsteps = 10\n[exosystem]\nS = [[1.0]]\n")
    assert main(["analyze", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("predsync: error: ")
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(["reproduce", "paper", "--out", str(afile)]) == 2
    assert "--out: expected a directory" in capsys.readouterr().err


def test_generate_refuses_its_output_before_generating(tmp_path, capsys, monkeypatch):
    def never(**kwargs):
        raise AssertionError("generated before the output was checked")

    monkeypatch.setattr("predsync.scenario.generate.random_scenario", never)
    argv = ["generate", "layered", "--agents", "2000", "--out"]
    for out, needle in ((tmp_path, "is a directory"), ("/dev/full", "is a character device")):
        assert main([*argv, str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"predsync: error: --out: {out} ")
        assert needle in err


def test_written_files_get_the_usual_permissions(tmp_path):
    """Atomic writes go through mkstemp (mode 0600); the result must be as open() makes it."""
    import os

    from predsync.core.fileio import write_atomic

    old = os.umask(0o022)
    try:
        write_atomic(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644


def test_bench_profile_json_and_table(capsys):
    import json

    argv = ["bench", "--profile", "--agents", "30", "--depth", "4", "--q", "2", "--samples", "8"]
    assert main([*argv, "--json"]) == 0
    prof = json.loads(capsys.readouterr().out)
    assert prof["agents"] == 30 and prof["samples"] == 8 and prof["edges"] > 0
    assert prof["ratio_estimate"] == pytest.approx(
        (prof["ms"]["plant"] + prof["ms"]["gather_xi"] + prof["ms"]["exact_observer"])
        / (prof["ms"]["plant"] + prof["ms"]["delay_free_observer"])
    )
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "delay-free observer" in out and "every lag set to 1" in out
    assert "whole-step ratio estimate" in out


def test_run_output_scales_with_the_network(tmp_path, capsys):
    """A summary of a few lines for any N; the per-edge table only for <= 20 edges or --verbose."""
    import re

    from predsync.scenario.generate import random_scenario
    from predsync.simulation.simulate import simulate

    sc = random_scenario(
        N=40, depth=5, mean_in_degree=2.0, delay_range=(1, 6), q=2, p=1, n_range=(1, 3),
        topology="layered", steps=80, controller="state", seed=3, name="g40",
    )  # fmt: skip
    path = tmp_path / "g40.toml"
    path.write_text(sc.to_toml())
    assert main(["run", str(path), "--quiet"]) == 0 and capsys.readouterr().out == ""
    assert main(["run", str(path)]) == 0
    short = capsys.readouterr().out.splitlines()
    ex = simulate(sc).exactness()
    n_edges = len(ex)
    assert n_edges > 20 and len(short) <= 10
    assert short[-1] == f"  (the table of {n_edges} edges: --verbose or --json)"
    # the certificate line counts what the result says, independently recomputed here
    T = simulate(sc).analysis.T
    by_T = sum(1 for (i, _r), k0 in ex.items() if k0 is not None and k0 <= T[i])
    m = re.search(r"exact by T_i\s+(\d+) of (\d+) agent edges", "\n".join(short))
    assert m and (int(m[1]), int(m[2])) == (by_T, n_edges)
    assert main(["run", str(path), "--verbose"]) == 0
    full = capsys.readouterr().out.splitlines()
    table = full[full.index("  edge   exact from   T_i") + 1 :]
    assert len(table) == n_edges
    for line, ((i, r), k0) in zip(table, sorted(ex.items()), strict=True):
        assert line.split() == [f"{i}->{r}", "never" if k0 is None else str(k0), str(T[i])]
