"""``mdcsan dynamics``: the paper's neuron-dynamics figures.

Fig. 2 (phase portraits): the change of the membrane potential per step, dV/dt (dt = 1, one
network timestep), against V at fixed inputs, with the equilibria (dV/dt = 0) marked, for the two
neurons the package simulates:

- LIF: the package's step ``V_t = d_v V_{t-1} + C_t`` (without a spike) is the Euler step of the
  paper's ``tau dV/dt = -V + I`` with ``tau = 1 / (1 - d_v)`` and ``I = tau C``, so
  ``dV/dt = C - (1 - d_v) V`` and the one equilibrium is ``V* = C / (1 - d_v)`` (stable);
- DN: ``dV/dt = V^2 - V - U + C`` (Eq. 7) with U held fixed; ``V^2 - V - U + C = 0`` has two
  equilibria when ``1 - 4 (C - U) > 0``, one when it is 0 and none when it is negative. Of the
  continuous equation the lower one is stable and the upper unstable. The neuron itself takes
  whole steps, ``V <- V + dV`` (dt = 1), and this map converges to an equilibrium V* only where
  ``|2 V*| < 1``: the lower equilibrium attracts only while it lies above -0.5 (``C - U > -3/4``);
  below, each step overshoots it, V oscillates with growing amplitude and the neuron fires.

Fig. 7: V, U, the input and the equilibria of a LIF and a DN neuron driven by a sine input in
[-1, 1], simulated with :func:`mdcsan.neurons.simulate`. The equilibria at step t are those of the
V update of that step: they use the step's current C_t and, for the DN, the U the update sees
(the previous step's U plus theta_s if the neuron spiked then).

Figures use matplotlib's object API (``Figure``, no pyplot), rendered to PNG by the Agg backend;
importing this module leaves matplotlib's global backend alone.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from ..neurons import THETA_STAR, simulate

if TYPE_CHECKING:
    from matplotlib.typing import LegendLocType  # matplotlib >= 3.9

#: Neuron constants of docs/design.md, 'Neurons', passed explicitly to ``simulate`` so the figures and
#: the equilibria use the same values.
CURRENT_DECAY = 0.5
VOLTAGE_DECAY = 0.75
THRESHOLD = 0.5

#: Currents of the LIF phase portrait: equilibria -0.4, 0.4 (below threshold: leaky) and 1.0
#: (above threshold: fires repeatedly).
LIF_CURRENTS = (-0.1, 0.1, 0.25)
#: Currents of the DN phase portrait with U = 0: two, two, one and no equilibria.
DN_CURRENTS = (-0.5, 0.0, 0.25, 0.5)

SINE_STEPS = 200
SINE_PERIOD = 100


def lif_dvdt(v: ArrayLike, current: ArrayLike, voltage_decay: float = VOLTAGE_DECAY) -> np.ndarray:
    """LIF membrane change per step without a spike: ``C - (1 - d_v) V``."""
    return np.asarray(current, dtype=np.float64) - (1.0 - voltage_decay) * np.asarray(v, dtype=np.float64)


def lif_equilibrium(current: ArrayLike, voltage_decay: float = VOLTAGE_DECAY) -> np.ndarray:
    """The LIF's single equilibrium ``V* = C / (1 - d_v)`` (= the paper's input I)."""
    return np.asarray(current, dtype=np.float64) / (1.0 - voltage_decay)


def dn_dvdt(v: ArrayLike, current: ArrayLike, u: ArrayLike = 0.0) -> np.ndarray:
    """DN membrane change per step (Eq. 7): ``V^2 - V - U + C``."""
    v = np.asarray(v, dtype=np.float64)
    return v * v - v - np.asarray(u, dtype=np.float64) + np.asarray(current, dtype=np.float64)


def dn_equilibrium_branches(current: ArrayLike, u: ArrayLike = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The DN's equilibria ``(1 -+ sqrt(1 - 4 (C - U))) / 2`` elementwise, as (lower, upper).

    The lower one is stable, the upper unstable; both are NaN where there is none and equal (0.5)
    where the discriminant is zero.
    """
    disc = 1.0 - 4.0 * (np.asarray(current, dtype=np.float64) - np.asarray(u, dtype=np.float64))
    root = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
    return 0.5 * (1.0 - root), 0.5 * (1.0 + root)


def dn_step_stable(v_eq: ArrayLike) -> np.ndarray:
    """Whether the DN's step ``V <- V + V^2 - V - U + C`` (U held) converges to the equilibrium
    ``v_eq``: the map's slope there, ``2 V*``, must be less than 1 in magnitude."""
    return np.abs(2.0 * np.asarray(v_eq, dtype=np.float64)) < 1.0


def dn_equilibria(current: float, u: float = 0.0) -> tuple[float, ...]:
    """The DN's equilibria at scalar C and U, ascending: two, one (V = 0.5) or none."""
    disc = 1.0 - 4.0 * (current - u)
    if np.isclose(disc, 0.0, rtol=0.0, atol=1e-12):
        return (0.5,)
    if disc < 0.0:
        return ()
    low, high = dn_equilibrium_branches(current, u)
    return float(low), float(high)


def sine_response(steps: int = SINE_STEPS, period: int = SINE_PERIOD) -> dict[str, dict[str, np.ndarray]]:
    """Drive one LIF and one DN (theta*) with ``x_t = sin(2 pi t / period)``, t = 0..steps-1.

    Returns ``{"lif": ..., "dn": ...}``; each holds ``simulate``'s traces (``current``, ``v``,
    ``spikes``, and ``u`` for the DN) plus ``x`` (the input) and the equilibria of each step's V
    update: ``equilibrium`` for the LIF; ``u_seen`` (the U the update uses), ``eq_lower`` and
    ``eq_upper`` (NaN where there is none) and ``lower_stable`` (whether the step converges to the
    lower one, :func:`dn_step_stable`) for the DN. All arrays are ``[steps]``.
    """
    x = np.sin(2.0 * np.pi * np.arange(steps) / period)
    lif = simulate("lif", x, current_decay=CURRENT_DECAY, voltage_decay=VOLTAGE_DECAY, threshold=THRESHOLD)
    lif.update(x=x, equilibrium=lif_equilibrium(lif["current"]))
    dn = simulate("dn", x, current_decay=CURRENT_DECAY, threshold=THRESHOLD, theta=THETA_STAR)
    theta_s = THETA_STAR[3]
    u_seen = np.concatenate([[0.0], dn["u"][:-1] + theta_s * dn["spikes"][:-1]])
    lower, upper = dn_equilibrium_branches(dn["current"], u_seen)
    dn.update(x=x, u_seen=u_seen, eq_lower=lower, eq_upper=upper, lower_stable=dn_step_stable(lower))
    return {"lif": lif, "dn": dn}


def plot_phase_portraits(path: Path) -> Path:
    """Write Fig. 2: dV/dt against V for the LIF and the DN at a few inputs, equilibria marked."""
    fig = Figure(figsize=(11.0, 4.4), dpi=120)
    ax_lif, ax_dn = fig.subplots(1, 2)
    colours = colormaps["viridis"]

    v = np.linspace(-1.0, 1.5, 400)
    for i, c in enumerate(LIF_CURRENTS):
        colour = colours(i / max(len(LIF_CURRENTS) - 1, 1) * 0.85)
        v_star = float(lif_equilibrium(c))
        ax_lif.plot(v, lif_dvdt(v, c), color=colour, lw=1.8, label=f"C = {c:g}: V* = {v_star:g}")
        ax_lif.plot([v_star], [0.0], "o", color=colour, ms=8, zorder=3)
        _flow_arrows(ax_lif, v, lif_dvdt(v, c), colour)
    ax_lif.set_xlim(v[0], v[-1])
    tau = 1.0 / (1.0 - VOLTAGE_DECAY)
    _decorate(ax_lif, f"(a) LIF: dV/dt = C − (1 − d_v)V  (τ dV/dt = −V + τC, τ = {tau:g})", "lower left")

    v = np.linspace(-1.0, 2.0, 400)
    for i, c in enumerate(DN_CURRENTS):
        colour = colours(i / max(len(DN_CURRENTS) - 1, 1) * 0.85)
        eq = dn_equilibria(c)
        names = {0: "no equilibrium", 1: "one equilibrium", 2: "two equilibria"}
        ax_dn.plot(v, dn_dvdt(v, c), color=colour, lw=1.8, label=f"C = {c:g}: {names[len(eq)]}")
        if len(eq) == 2:
            ax_dn.plot([eq[0]], [0.0], "o", color=colour, ms=8, zorder=3)
            ax_dn.plot([eq[1]], [0.0], "o", mfc="white", mec=colour, mew=2, ms=8, zorder=3)
        elif len(eq) == 1:
            ax_dn.plot(eq, [0.0], "o", color=colour, fillstyle="left", mfc=colour, mfcalt="white", ms=8, zorder=3)
        _flow_arrows(ax_dn, v, dn_dvdt(v, c), colour)
    ax_dn.set_xlim(v[0], v[-1])
    ax_dn.set_ylim(-0.9, 2.2)
    _decorate(ax_dn, "(b) DN: dV/dt = V² − V − U + C  (U = 0 held fixed; only C − U matters)", "upper center")

    fig.text(0.01, 0.01, "Filled circle: stable equilibrium; open: unstable; half-filled: semi-stable. "
             "Arrows: direction of change of V. Dimensionless units (the paper sets mV and ms to 1); dt = 1 step.",
             fontsize=7.5, color="0.3")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path)
    return path


def plot_sine_response(path: Path, steps: int = SINE_STEPS, period: int = SINE_PERIOD) -> Path:
    """Write Fig. 7: V, U, input and equilibria of a LIF and a DN neuron under a sine input."""
    traces = sine_response(steps, period)
    t = np.arange(steps)
    fig = Figure(figsize=(10.0, 7.0), dpi=120)
    ax_lif, ax_dn = fig.subplots(2, 1, sharex=True)

    lif = traces["lif"]
    ax_lif.plot(t, lif["x"], color="tab:blue", lw=1.4, label="input x (sine)")
    ax_lif.plot(t, lif["v"], color="tab:red", lw=1.4, label="membrane potential V")
    ax_lif.plot(t, lif["equilibrium"], color="goldenrod", lw=1.8, label="stable equilibrium\nV* = C / (1 − d_v)")
    _spike_ticks(ax_lif, t, lif["spikes"])
    ax_lif.axhline(THRESHOLD, color="0.4", ls=":", lw=1, label=f"threshold V_th = {THRESHOLD:g}")
    ax_lif.set_title(f"(a) LIF (d_c = {CURRENT_DECAY:g}, d_v = {VOLTAGE_DECAY:g}): "
                     f"{int(lif['spikes'].sum())} spikes in {steps} steps")

    dn = traces["dn"]
    ax_dn.plot(t, dn["x"], color="tab:blue", lw=1.4, label="input x (sine)")
    ax_dn.plot(t, dn["v"], color="tab:red", lw=1.4, label="membrane potential V")
    ax_dn.plot(t, dn["u"], color="tab:green", lw=1.4, label="resistance term U")
    stable = dn["lower_stable"]
    ax_dn.plot(t, np.where(stable, dn["eq_lower"], np.nan), color="goldenrod", lw=1.8,
               label="stable equilibrium (V step converges)")
    ax_dn.plot(t, np.where(stable, np.nan, dn["eq_lower"]), color="goldenrod", lw=1.4, ls="--",
               label="unstable equilibrium (V step\novershoots or diverges)")
    ax_dn.plot(t, dn["eq_upper"], color="goldenrod", lw=1.4, ls="--")
    _spike_ticks(ax_dn, t, dn["spikes"])
    ax_dn.axhline(THRESHOLD, color="0.4", ls=":", lw=1, label=f"threshold V_th = {THRESHOLD:g}")
    theta = ", ".join(f"{v:g}" for v in THETA_STAR)
    ax_dn.set_title(f"(b) DN (θ* = ({theta}), d_c = {CURRENT_DECAY:g}): "
                    f"{int(dn['spikes'].sum())} spikes in {steps} steps")
    ax_dn.set_xlabel("timestep")

    for ax in (ax_lif, ax_dn):
        ax.set_ylabel("value (dimensionless)")
        ax.grid(alpha=0.3)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    fig.text(0.01, 0.01, f"Input x_t = sin(2πt / {period}); current C_t = d_c C_(t−1) + x_t. V is shown after each "
             "step's update, before the reset; black ticks: spikes.\nEquilibria: dV/dt = 0 at the step's current C "
             "(and, for the DN, the U of that step's update, held fixed); gaps: no equilibrium.",
             fontsize=7.5, color="0.3")
    fig.tight_layout(rect=(0, 0.045, 1, 1))
    fig.savefig(path)
    return path


def make_dynamics(out: Path) -> list[Path]:
    """Write ``fig2_phase_portraits.png`` and ``fig7_sine_response.png`` into ``out`` (created if
    needed); returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_phase_portraits(out / "fig2_phase_portraits.png"), plot_sine_response(out / "fig7_sine_response.png")]


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``dynamics`` subcommand."""
    parser = subparsers.add_parser(
        "dynamics",
        help="neuron-dynamics figures (paper's Fig. 2 and Fig. 7)",
        description="Phase portraits of the LIF and dynamic neuron with their equilibria (Fig. 2) and their "
        "response to a sine input (Fig. 7).",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the figures")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``mdcsan dynamics`` from parsed arguments; prints the figures' paths."""
    for path in make_dynamics(args.out):
        print(path)
    return 0


def _decorate(ax: Axes, title: str, legend_loc: LegendLocType) -> None:
    ax.axhline(0.0, color="black", lw=0.8)
    ax.axvline(THRESHOLD, color="0.4", ls=":", lw=1)
    ax.axvspan(THRESHOLD, ax.get_xlim()[1], color="0.9", zorder=0)
    ax.text(0.99, 0.03, "shaded, V > V_th: spike, then reset", transform=ax.transAxes, ha="right",
            fontsize=8, color="0.35")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("membrane potential V")
    ax.set_ylabel("dV/dt (change of V per step)")
    ax.legend(loc=legend_loc, fontsize=8, frameon=False)


def _flow_arrows(ax: Axes, v: np.ndarray, dvdt: np.ndarray, colour) -> None:
    for i in np.linspace(0, v.size - 1, 9).astype(int)[1:-1]:
        ax.plot(v[i], dvdt[i], marker=">" if dvdt[i] > 0 else "<", color=colour, ms=6, ls="none")


def _spike_ticks(ax: Axes, t: np.ndarray, spikes: np.ndarray) -> None:
    fired = t[spikes > 0]
    top = ax.get_ylim()[1]
    ax.plot(fired, np.full(fired.size, top), "|", color="black", ms=8, label="spikes")
