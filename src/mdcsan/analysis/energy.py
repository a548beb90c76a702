"""Synaptic operations and energy per action, the spiking actors against DAN and Pop-DAN.

Each actor counts its own operations (:meth:`~mdcsan.actors.Actor.operations`, a spiking actor's
from the firing rates of its layers and its neuron kind's update); this module prices them and
tabulates a run's. What is counted, for one action (one forward pass of one observation; T
timesteps for a spiking actor, one pass for an MLP):

- **Synaptic operations of the dense layers.** A layer ``in -> out`` fed by spikes costs one
  accumulate (AC) per presynaptic spike and postsynaptic neuron: ``spikes * out`` ACs, where
  ``spikes`` is the number of spikes its ``in`` inputs emit over the T steps. A layer fed by analog
  values costs ``in * out`` multiply-accumulates (MAC). With the ``pop`` coding the first layer's
  input ``A`` is the same at every step, so ``W1 A + b1`` is computed once per forward pass
  (hoisted, docs/design.md, 'Fast paths'): ``in * out`` MACs, reported as ``mac``; the naive figure, the same
  product recomputed at each of the T steps, ``T * in * out``, is reported as ``mac_naive``.
- **Encoder** (population actors): one MAC per Gaussian activation, ``N * J`` (its ``exp`` is not
  costed separately); ``poi``: one MAC per state dimension for the linear map onto [0, 1].
- **Decoder** (population actors): one MAC per output neuron, ``M * J_out``, for
  ``a_m = w_m . fr_m + b_m`` (the ``rate`` readout). A voltage readout (ILC-SAN's non-spiking
  output neurons, ``u_t = u_{t-1} + w_m . O_t,m + b_m``) is driven by the output spikes instead:
  one AC per output spike, ``rate_output * M * J_out * T``, reported as ``decoder_ac``.
- **Intra-layer connections** (ILC-SAN's output populations): the output spikes of steps 1..T-1
  are fed back to the next step, each to the neurons of its population it connects to (J_out with
  a full matrix, J_out - 1 without self-connections, 1 with self-connections only):
  ``rate_output_fed_back * M * J_out * (T - 1) * fan_out`` ACs, reported as ``intra_ac``
  (``output_fed_back`` is the output rate over steps 1..T-1, recorded in ``firing_rates.csv``).
  An ILC-SAN actor with ``pop-det`` coding thus has no MAC but its encoder's.
- **Neuron updates**, counted apart: every spiking neuron's state update at every step costs what
  its kind declares (:attr:`~mdcsan.neurons.NeuronKind.ops`; LIF 2 MACs, DN 4 MACs and 1 AC),
  reported as ``neuron_mac`` and ``neuron_ac``; ``energy_with_updates_pj`` includes them. The
  totals ``ac``, ``mac``, ``energy_pj`` and the ratios to dan and pop-dan leave them out.

Not counted, for every actor alike: biases, activation functions (ReLU, tanh), the ``pop-det``
coder's pseudo-voltage, random numbers of the stochastic codings, and memory traffic. The AC count
is what event-driven (neuromorphic) hardware performs; a GPU runs dense products whatever the
spikes.

Energy is an estimate at 45 nm for 32-bit floating point (Horowitz, ISSCC 2014): 0.9 pJ per AC,
4.6 pJ per MAC (3.7 pJ multiply + 0.9 pJ add).
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..actors import Actor, SpikingActor, make_actor, recorded_options
from ..config import read_record
from ..errors import UserError
from .tables import aligned, write_rows

#: Energy of one 32-bit floating-point accumulate at 45 nm, in pJ (Horowitz 2014).
E_AC_PJ = 0.9
#: Energy of one 32-bit floating-point multiply-accumulate at 45 nm, in pJ (Horowitz 2014).
E_MAC_PJ = 4.6

#: Columns of the energy table, in order (``rate_*`` are the firing rates the counts come from).
TABLE_FIELDS = (
    "seed", "step", "actor", "coding", "timesteps",
    "rate_input", "rate_hidden1", "rate_hidden2", "rate_output", "rate_output_fed_back",
    "encoder_mac", "synaptic_ac", "synaptic_mac", "synaptic_mac_naive", "intra_ac", "decoder_ac", "decoder_mac",
    "ac", "mac", "mac_naive", "energy_pj", "energy_naive_pj", "neuron_mac", "neuron_ac", "energy_with_updates_pj",
    "dan_mac", "dan_energy_pj", "pop_dan_mac", "pop_dan_energy_pj",
    "dan_over_actor", "pop_dan_over_actor",
)


def energy_pj(ac: float, mac: float) -> float:
    """Estimated energy in pJ of ``ac`` accumulates and ``mac`` multiply-accumulates."""
    return E_AC_PJ * ac + E_MAC_PJ * mac


def actor_ops(actor: Actor, rates: Mapping[str, float] | None = None) -> dict[str, Any]:
    """Operations and energy per action of ``actor`` (any actor of :func:`mdcsan.actors.make_actor`):
    its :meth:`~mdcsan.actors.Actor.operations` for ``rates`` (a spiking actor's firing rates,
    spikes per neuron and timestep, of every layer whose spikes feed a dense layer), priced.

    Returns a flat dict: ``actor`` and the parts of :meth:`~mdcsan.actors.Actor.operations`, the
    totals ``ac``, ``mac``, ``mac_naive``, ``energy_pj`` and ``energy_naive_pj`` (without the
    neurons' updates), and ``energy_with_updates_pj`` (with them; module docstring).
    """
    parts = actor.operations(rates)
    encoder, decoder = parts["encoder_mac"], parts["decoder_mac"]
    mac = encoder + parts["synaptic_mac"] + decoder
    mac_naive = encoder + parts["synaptic_mac_naive"] + decoder
    ac = parts["synaptic_ac"] + parts["intra_ac"] + parts["decoder_ac"]
    return {"actor": actor.name, **parts, "ac": ac, "mac": mac, "mac_naive": mac_naive,
            "energy_pj": energy_pj(ac, mac), "energy_naive_pj": energy_pj(ac, mac_naive),
            "energy_with_updates_pj": energy_pj(ac + parts["neuron_ac"], mac + parts["neuron_mac"])}


#: The layers a spiking actor's ``firing_rates.csv`` may hold, from input to output.
LAYERS = ("input", "hidden1", "hidden2", "output", "output_fed_back")


def read_firing_rates(path: Path, until: int | None = None) -> dict[int, dict[int, dict[str, float]]]:
    """``{seed: {step: {layer: rate}}}`` from a ``seed,step,layer,rate`` CSV (a run's
    ``firing_rates.csv``: spikes per neuron and timestep at each evaluation); with ``until``, only
    the steps at or before it.

    Raises:
        UserError: the file is missing, lacks those columns, or has a line that does not parse.
    """
    if not path.is_file():
        raise UserError(f"no {path.name} in {path.parent}: firing rates are written at each evaluation; "
                        "let the run reach its first evaluation")
    by_seed: dict[int, dict[int, dict[str, float]]] = {}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        absent = {"seed", "step", "layer", "rate"} - set(reader.fieldnames or ())
        if absent:
            raise UserError(f"{path} lacks the columns {', '.join(sorted(absent))}; "
                            "its header must be seed,step,layer,rate")
        for line, row in enumerate(reader, start=2):
            try:
                seed, step, rate = int(row["seed"]), int(row["step"]), float(row["rate"])
            except (TypeError, ValueError) as err:
                raise UserError(f"{path}, line {line}: cannot read {row} ({err}); fix or delete that line") from err
            if until is None or step <= until:
                by_seed.setdefault(seed, {}).setdefault(step, {})[row["layer"]] = rate
    return by_seed


def _last_rates(path: Path, seeds: Sequence[int],
                until: int | None = None) -> dict[int, tuple[int, dict[str, float]]]:
    """``{seed: (last evaluation step, {layer: rate})}`` of :func:`read_firing_rates`; with
    ``until``, the last evaluation at or before that step."""
    by_seed = read_firing_rates(path, until)
    absent_seeds = [s for s in seeds if s not in by_seed]
    if absent_seeds:
        when = "" if until is None else f" at or before step {until}"
        raise UserError(f"{path} has no firing rates{when} for seed(s) {', '.join(map(str, absent_seeds))} of the "
                        "run; let the run reach its first evaluation")
    return {s: (max(by_seed[s]), by_seed[s][max(by_seed[s])]) for s in seeds}


def energy_table(run_dir: str | Path, until: int | None = None) -> list[dict[str, Any]]:
    """One row per seed of a spiking run: the operations and energy per action of its policy at the
    last evaluation step (at or before ``until`` when given; from ``firing_rates.csv``), beside
    those of ``dan`` and ``pop-dan`` of the same task sizes, hidden sizes and population sizes.
    Columns: :data:`TABLE_FIELDS` (``*_over_actor``: energy of that MLP divided by the spiking
    actor's)."""
    run_dir = Path(run_dir)
    config = read_record(run_dir, ("actor", "seeds", "obs_dim", "act_dim"))
    name = config["actor"]
    options = recorded_options(name, dict(config.get("actor_options") or {}))
    obs_dim, act_dim = int(config["obs_dim"]), int(config["act_dim"])
    try:
        actor = make_actor(name, obs_dim, act_dim, **options)
    except (ValueError, TypeError) as err:
        raise UserError(f"cannot rebuild the actor of {run_dir / 'config.json'}: {err}") from err
    if not isinstance(actor, SpikingActor):
        raise UserError(f"{run_dir} holds a {name!r} run, which does not spike; `mdcsan energy` compares a "
                        "spiking run (mdc-san, lif-san, ilc-san) with dan and pop-dan: pass a spiking run folder")
    hidden = actor.options["hidden_sizes"]
    dan = actor_ops(make_actor("dan", obs_dim, act_dim, hidden_sizes=hidden))
    pop_dan = actor_ops(make_actor("pop-dan", obs_dim, act_dim, hidden_sizes=hidden,
                                   pop_size=actor.options["pop_size"], out_pop_size=actor.options["out_pop_size"]))
    rows = []
    last = _last_rates(run_dir / "firing_rates.csv", [int(s) for s in config["seeds"]], until)
    for seed, (step, rates) in last.items():
        ops = actor_ops(actor, rates)
        row: dict[str, Any] = {"seed": seed, "step": step, "coding": actor.coding}
        row.update({f"rate_{layer}": rates.get(layer)
                    for layer in LAYERS})
        row.update(ops)
        row.update({"dan_mac": dan["mac"], "dan_energy_pj": dan["energy_pj"], "pop_dan_mac": pop_dan["mac"],
                    "pop_dan_energy_pj": pop_dan["energy_pj"],
                    "dan_over_actor": dan["energy_pj"] / ops["energy_pj"],
                    "pop_dan_over_actor": pop_dan["energy_pj"] / ops["energy_pj"]})
        rows.append({k: row[k] for k in TABLE_FIELDS})
    return rows


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Write the table rows (:data:`TABLE_FIELDS`) to ``path``."""
    write_rows(rows, TABLE_FIELDS, path)


def plot(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Bar chart of operations (AC, MAC) and energy per action, the run's spiking actor (mean over
    seeds, one dot per seed) against ``pop-dan`` and ``dan``; saved to ``path``."""
    from matplotlib.figure import Figure

    label = f"{rows[0]['actor']} ({rows[0]['coding']})"
    names = [label, "pop-dan", "dan"]
    def mean(key: str) -> float:
        return sum(r[key] for r in rows) / len(rows)

    ac = [mean("ac"), 0.0, 0.0]
    mac = [mean("mac"), rows[0]["pop_dan_mac"], rows[0]["dan_mac"]]
    energy_nj = [mean("energy_pj") / 1e3, rows[0]["pop_dan_energy_pj"] / 1e3, rows[0]["dan_energy_pj"] / 1e3]
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax_ops, ax_e = fig.subplots(1, 2)
    x = range(len(names))
    ax_ops.bar([i - 0.2 for i in x], ac, width=0.4, label="AC (spike-driven)")
    ax_ops.bar([i + 0.2 for i in x], mac, width=0.4, label="MAC")
    ax_ops.set(xticks=list(x), xticklabels=names, ylabel="operations per action")
    ax_ops.legend()
    ax_e.bar(list(x), energy_nj, color=["tab:green", "tab:gray", "tab:gray"])
    ax_e.plot([0] * len(rows), [r["energy_pj"] / 1e3 for r in rows], "k.", label="one seed (bar: mean)")
    ax_e.set(xticks=list(x), xticklabels=names, ylabel="energy per action (nJ), 45 nm estimate")
    ax_e.legend(loc="upper left")
    fig.suptitle(f"Operations and energy per action (T = {rows[0]['timesteps']}; "
                 f"{E_AC_PJ} pJ/AC, {E_MAC_PJ} pJ/MAC)")
    fig.savefig(path, dpi=120)


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The table as aligned text: per seed, the spiking actor's ACs, MACs (and how many of them are
    the encoder's) and energy (nJ) against pop-dan and dan, then its energy with its neurons'
    updates."""
    header = ["seed", "step", "AC", "MAC", "of which encoder", "MAC naive", "energy nJ", "pop-dan nJ", "dan nJ",
              "pop-dan/actor", "dan/actor", "with updates nJ"]
    body = [[str(r["seed"]), str(r["step"]), f"{r['ac']:.0f}", f"{r['mac']:.0f}", f"{r['encoder_mac']:.0f}",
             f"{r['mac_naive']:.0f}",
             f"{r['energy_pj'] / 1e3:.2f}", f"{r['pop_dan_energy_pj'] / 1e3:.2f}", f"{r['dan_energy_pj'] / 1e3:.2f}",
             f"{r['pop_dan_over_actor']:.2f}", f"{r['dan_over_actor']:.2f}",
             f"{r['energy_with_updates_pj'] / 1e3:.2f}"] for r in rows]
    return aligned(header, body)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``mdcsan energy RUN_DIR [--out DIR] [--json] [--until STEP]``."""
    p = subparsers.add_parser(
        "energy", help="synaptic operations and energy per action of a spiking run, against dan and pop-dan",
        description="Count the operations per action of each seed's policy from the firing rates of the "
                    "run's last evaluation (ACs for spikes, MACs for analog products) and estimate their "
                    f"energy at 45 nm ({E_AC_PJ} pJ per AC, {E_MAC_PJ} pJ per MAC, Horowitz 2014), beside "
                    "dan and pop-dan of the same sizes.")
    p.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a spiking run folder written by `mdcsan train`")
    p.add_argument("--out", metavar="DIR", type=Path, help="write energy.csv and energy.png into DIR")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of a text table")
    p.add_argument("--until", type=int, metavar="STEP",
                   help="the firing rates of the last evaluation at or before STEP (default: the last one)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """The ``energy`` subcommand: print the table, and write CSV and figure with ``--out``."""
    rows = energy_table(args.run_dir, args.until)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_csv(rows, args.out / "energy.csv")
        plot(rows, args.out / "energy.png")
    print(json.dumps(rows, indent=2) if args.json else format_table(rows))
    return 0
