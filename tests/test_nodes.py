"""Nodes (information structure, message formats, zero prehistory), files, CLI, errors."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys

import numpy as np
import pytest

from predsync.core.errors import PredsyncError
from predsync.scenario.builtin import PAPER_DELAYS, paper_example
from predsync.simulation.engines.reference import ReferenceNetwork
from predsync.simulation.nodes import AgentNode, ExosystemNode, InEdge, OutEdge
from predsync.simulation.prepared import prepare
from predsync.simulation.simulate import simulate
from predsync.theory.design import design

LOCAL_DATA = {
    "A",
    "B",
    "C",
    "K",
    "K_xi",
    "L",
    "S",
    "beta",
    "in_edges",
    "out_edges",
    "method",
    "controller",
    "xi0",
    "xhat0",
    "receive",
    # protocol settings: how the node reads its clock and re-plans its horizons
    "clock",
    "clock_window",
    "horizons",
    "adapt_after",
}


def test_agent_node_takes_local_data_only():
    """The constructor admits only the agent's own data (the paper's Remark)."""
    params = set(inspect.signature(AgentNode).parameters)
    assert params == LOCAL_DATA
    assert set(inspect.signature(ExosystemNode).parameters) == {"S", "v0", "out_edges", "method"}


def test_agent_node_from_local_data_reproduces_network_run():
    """Agent 3 of the paper, built by hand from its local data and fed the messages it
    receives in the network, computes the same u, xi and outgoing windows."""
    sc = paper_example(steps=40)
    des = design(sc)
    net = ReferenceNetwork(prepare(sc, design=des), "exact", "state")
    ag, ad = sc.agent(3), des.agent(3)
    mine = AgentNode(
        A=ag.A,
        B=ag.B,
        C=ag.C,
        K=ad.K,
        K_xi=ad.K_xi,
        S=sc.exosystem.S,
        beta=des.beta,
        in_edges={1: InEdge(weight=1.0, delay=11)},
        out_edges={4: OutEdge(delay=12, window=0)},
    )
    sent_by_1 = {}
    for k in range(sc.steps + 1):
        x3 = net.x[3].copy()
        rec = net.step(k)
        sent_by_1[k] = rec["agents"][1]["outbox"][3]
        arrived = sent_by_1.get(k - 11)  # the message sent 11 steps ago, stamped k - 11
        u, out = mine.step(k, {1: [arrived] if arrived else []}, x3)
        np.testing.assert_allclose(u, rec["agents"][3]["u"], atol=1e-13)
        assert out[4].stamp == k
        np.testing.assert_allclose(
            out[4].payload, rec["agents"][3]["outbox"][4].payload, atol=1e-13
        )
        np.testing.assert_allclose(mine.xi, net.agents[3].xi, atol=1e-13)


def test_message_window_sizes_match_table_1():
    sc = paper_example()
    net = ReferenceNetwork(prepare(sc, design=design(sc)), "exact", "state")
    net.step(0)
    # exosystem: one window per out-edge, captured by re-stepping a copy at k = 0
    exo = ExosystemNode(
        sc.exosystem.S,
        sc.exosystem.v0,
        {i: OutEdge(t, net.windows[(0, i)]) for (j, i), t in PAPER_DELAYS.items() if j == 0},
    )
    shapes = {(0, i): m.payload.shape for i, m in exo.step(0).items()}
    for i, node in net.agents.items():
        shapes.update({(i, r): m.payload.shape for r, m in node.last_outbox.items()})
    # P_{j,i} = {0..w_i}, w = (21, 9, 11, 0) for agents 1..4
    assert shapes == {
        (0, 1): (22, 2),
        (0, 2): (10, 2),
        (1, 2): (10, 2),
        (1, 3): (12, 2),
        (1, 4): (1, 2),
        (2, 4): (1, 2),
        (3, 4): (1, 2),
    }
    total = sum(s[0] for s in shapes.values())
    assert total == net.analysis.load["full_window_arrays"] == 57


def test_zero_prehistory_eq22():
    """Before any message arrives: xi(k+1) = S_hat xi(k), Xi_{i,r,s}(k) = S_hat^{tau+s} xi(k)."""
    S = paper_example().exosystem.S
    beta = 0.25
    node = AgentNode(
        A=np.eye(2),
        B=np.eye(2),
        C=np.eye(2),
        K=-0.5 * np.eye(2),
        K_xi=np.eye(2),
        S=S,
        beta=beta,
        in_edges={0: InEdge(1.0, 3), 2: InEdge(1.0, 5)},
        out_edges={5: OutEdge(delay=2, window=3)},
        xi0=np.array([0.3, -0.7]),
    )
    S_hat = S - beta * 2.0 * S
    xi = np.array([0.3, -0.7])
    for k in range(3):
        u, out = node.step(k, {0: None, 2: None}, np.zeros(2))
        np.testing.assert_allclose(u, xi)  # K 0 + K_xi xi
        expected = np.array([np.linalg.matrix_power(S_hat, 2 + s) @ xi for s in range(4)])
        np.testing.assert_allclose(out[5].payload, expected, atol=1e-14)
        xi = S_hat @ xi
        np.testing.assert_allclose(node.xi, xi, atol=1e-14)


def test_uncompensated_zero_before_first_arrival():
    """The comparison methods also see zeros before the first arrival."""
    res = simulate(paper_example(steps=10), method="uncompensated")
    S = paper_example().exosystem.S
    # agent 1 hears v first at k = 4: xi_1(k) = S_hat^k xi_1(0) = 0 for k <= 4
    assert np.all(res.xi[:5, 0] == 0) and np.any(res.xi[5, 0] != 0)
    np.testing.assert_allclose(res.xi[5, 0], 0.25 * S @ res.v[0])


def test_netcdf_round_trip_with_plain_xarray(tmp_path):
    xr = pytest.importorskip("xarray")
    res = simulate(paper_example(steps=50), method="exact", controller="output")
    path = res.to_netcdf(tmp_path / "run.nc")
    code = (
        "import sys, json, xarray as xr\n"
        f"ds = xr.open_dataset({str(path)!r})\n"
        "assert 'predsync' not in sys.modules\n"
        "print(json.dumps({'method': ds.attrs['method'], 'controller': ds.attrs['controller'],"
        " 'steps': int(ds.attrs['steps']), 'vars': sorted(ds.data_vars),"
        " 'e': ds['e'].values[:, :, 0].tolist()}))\n"
    )
    out = json.loads(
        subprocess.run(
            [sys.executable, "-c", code], check=True, capture_output=True, text=True
        ).stdout
    )
    assert (out["method"], out["controller"], out["steps"]) == ("exact", "output", 50)
    # one variable per quantity, not one per agent or edge (docs/results.md)
    assert {"v", "xi", "y", "e", "x", "u", "xhat", "prediction", "state_mask"} <= set(out["vars"])
    assert not any(name.startswith(("x_", "prediction_1")) for name in out["vars"])
    np.testing.assert_array_equal(np.array(out["e"]), res.e[:, :, 0])
    ds = xr.open_dataset(path)
    np.testing.assert_array_equal(ds["xi"].values, res.xi)
    for i in range(1, 5):
        np.testing.assert_array_equal(ds.x.sel(agent=i).values, res.x[i - 1])
        np.testing.assert_array_equal(ds.xhat.sel(agent=i).values, res.xhat[i - 1])
        np.testing.assert_array_equal(ds.u.sel(agent=i).values, res.u[i - 1])
    edge = lambda j, r: int(np.flatnonzero((ds.edge_from == j) & (ds.edge_to == r))[0])  # noqa: E731
    np.testing.assert_array_equal(ds.prediction[:, edge(2, 4)].values, res.predictions[(2, 4)])
    assert int(ds.prediction_exact_from[edge(1, 3)]) == 4
    assert np.isnan(ds.prediction[:, edge(0, 1)]).all()  # node 0 sends S^h v, not recorded
    ds.close()


def test_csv_outputs(tmp_path):
    import pandas as pd

    res = simulate(paper_example(steps=20), method="propagated")
    df = pd.read_csv(res.to_csv(tmp_path / "out.csv"))
    assert list(df.columns) == ["k", "agent", "y", "e", "reference", "v_1", "v_2"]
    assert len(df) == 21 * 4
    row = df[(df.k == 17) & (df.agent == 3)].iloc[0]
    assert row.e == res.e[17, 2, 0] and row.v_2 == res.v[17, 1]
    assert row.reference == res.v[17, 1]  # -F v with F = [0, -1]: v_2


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(method="fast"), "method"),
        (dict(controller="lqg"), "controller"),
        (dict(engine="gpu"), "engine"),
        (dict(recompute="never"), "recompute"),
        (dict(steps=-3), "steps"),
        (dict(windows={(2, 3): 4}), "windows"),
    ],
)
def test_bad_values_give_one_line_errors(kwargs, name):
    with pytest.raises(PredsyncError) as exc:
        simulate(paper_example(steps=5), **kwargs)
    msg = str(exc.value)
    assert msg.startswith(f"{name}") and "\n" not in msg


def test_cli_run_json(tmp_path, capsys):
    from pathlib import Path

    from predsync.cli import main

    toml = Path(__file__).resolve().parents[1] / "scenarios" / "paper_example.toml"
    if not toml.exists():
        pytest.skip("scenarios/paper_example.toml not shipped yet")
    out = tmp_path / "run.nc"
    assert (
        main(["run", str(toml), "--method", "exact", "--steps", "120", "--json", "--out", str(out)])
        == 0
    )
    s = json.loads(capsys.readouterr().out)
    for key in (
        "method",
        "controller",
        "steps",
        "ise",
        "final_abs_e",
        "observer_error_final",
        "prediction_exact_from",
        "T",
        "w",
    ):
        assert key in s
    assert s["prediction_exact_from"] == {"1->2": 4, "1->3": 4, "1->4": 4, "2->4": 10, "3->4": 15}
    assert s["T"] == {"1": 4, "2": 10, "3": 15, "4": 27} and s["w"]["1"] == 21
    assert out.exists() and out.with_suffix(".csv").exists()
    ref = simulate(paper_example(steps=120), method="exact").metrics()
    assert s["ise"] == pytest.approx(ref["ise"], rel=1e-12)
    assert main(["run", str(toml), "--method", "delay-free", "--json", "--steps", "30"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert "prediction_exact_from" not in s and s["method"] == "delay-free"


def test_cli_bad_controller_exits_2(capsys):
    from predsync.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["run", "paper-example", "--controller", "lqg"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--controller" in err[-1]
