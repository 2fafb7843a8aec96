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


def test_written_files_get_the_usual_permissions(tmp_path):
    """Atomic writes go through mkstemp (mode 0600); the result must be as open() makes it."""
    import os

    from predsync.fileio import write_atomic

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
