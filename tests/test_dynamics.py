"""Neuron-dynamics figures: equilibria by hand and against the simulated neurons, figures, CLI."""

import argparse

import numpy as np
import pytest

from mdcsan.analysis import dynamics
from mdcsan.analysis.dynamics import (
    dn_dvdt,
    dn_equilibria,
    dn_equilibrium_branches,
    dn_step_stable,
    lif_dvdt,
    lif_equilibrium,
    sine_response,
)
from mdcsan.neurons import THETA_STAR, simulate

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("current, u, expected", [
    (0.0, 0.0, (0.0, 1.0)),                          # V^2 - V = 0
    (-0.5, 0.0, ((1 - 3 ** 0.5) / 2, (1 + 3 ** 0.5) / 2)),
    (0.25, 0.0, (0.5,)),                             # double root
    (0.5, 0.25, (0.5,)),                             # only C - U matters
    (0.5, 0.0, ()),                                  # no equilibrium
    (0.0, -1.0, ()),
])
def test_dn_equilibria_by_hand(current, u, expected):
    assert dn_equilibria(current, u) == pytest.approx(expected)


def test_dn_equilibria_are_zeros_of_dvdt():
    rng = np.random.default_rng(0)
    c, u = rng.uniform(-2, 1, 200), rng.uniform(-1, 1, 200)
    low, high = dn_equilibrium_branches(c, u)
    has = 1 - 4 * (c - u) >= 0
    assert has.any() and (~has).any()
    np.testing.assert_allclose(dn_dvdt(low[has], c[has], u[has]), 0, atol=1e-12)
    np.testing.assert_allclose(dn_dvdt(high[has], c[has], u[has]), 0, atol=1e-12)
    assert np.all(low[has] <= high[has])
    assert np.isnan(low[~has]).all() and np.isnan(high[~has]).all()


def test_dn_step_stability():
    np.testing.assert_array_equal(dn_step_stable([0.0, -0.4, 0.49, -0.6, 0.5, 1.0]),
                                  [True, True, True, False, False, False])


def test_lif_equilibrium_is_where_the_simulated_lif_settles():
    assert lif_equilibrium(0.25) == pytest.approx(1.0)
    assert lif_dvdt(1.0, 0.25) == pytest.approx(0.0)
    # constant x = 0.05: C -> 0.05 / (1 - 0.5) = 0.1, V -> 0.1 / (1 - 0.75) = 0.4 < V_th: no spike
    out = simulate("lif", np.full(200, 0.05))
    assert out["spikes"].sum() == 0
    assert out["v"][-1] == pytest.approx(float(lif_equilibrium(out["current"][-1])), abs=1e-9)
    assert out["v"][-1] == pytest.approx(0.4, abs=1e-9)


def test_dn_settles_on_its_stable_equilibrium():
    out = simulate("dn", np.full(300, -0.1), theta=THETA_STAR)
    assert out["spikes"].sum() == 0
    low, _ = dn_equilibrium_branches(out["current"][-1], out["u"][-1])
    assert out["v"][-1] == pytest.approx(float(low), abs=1e-9)
    assert dn_step_stable(low)


def test_sine_response_equilibria_use_the_state_each_update_sees():
    traces = sine_response(steps=200, period=100)
    lif, dn = traces["lif"], traces["dn"]
    assert all(a.shape == (200,) for tr in traces.values() for a in tr.values())
    np.testing.assert_allclose(lif["x"], np.sin(2 * np.pi * np.arange(200) / 100))
    assert lif["x"].min() == pytest.approx(-1, abs=1e-3) and lif["x"].max() == pytest.approx(1, abs=1e-3)
    np.testing.assert_allclose(lif["equilibrium"], lif["current"] / 0.25)
    # the DN's V update at step t starts from the reset V and u_seen[t], with current[t]
    theta_r = THETA_STAR[2]
    v_prev = np.concatenate([[0.0], np.where(dn["spikes"][:-1] > 0, theta_r, dn["v"][:-1])])
    np.testing.assert_allclose(dn["v"], v_prev + dn_dvdt(v_prev, dn["current"], dn["u_seen"]), atol=1e-12)
    has = ~np.isnan(dn["eq_lower"])
    np.testing.assert_allclose(dn_dvdt(dn["eq_upper"][has], dn["current"][has], dn["u_seen"][has]), 0, atol=1e-9)
    assert has.any() and (~has).any()
    assert dn["spikes"].sum() > 0 and lif["spikes"].sum() > 0
    np.testing.assert_array_equal(dn["lower_stable"], dn_step_stable(dn["eq_lower"]))


def test_cli_writes_both_figures(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="mdcsan")
    dynamics.add_parser(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "figs"
    args = parser.parse_args(["dynamics", "--out", str(out)])
    assert args.func is dynamics.run and args.out == out
    assert args.func(args) == 0
    paths = sorted(out.iterdir())
    assert [p.name for p in paths] == ["fig2_phase_portraits.png", "fig7_sine_response.png"]
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC and p.stat().st_size > 20_000
    assert capsys.readouterr().out.split() == [str(p) for p in paths]
    with pytest.raises(SystemExit):
        parser.parse_args(["dynamics"])  # --out is required
