"""A neuron kind of the user's own, defined here and not in the package (docs/contributing.md, 'A new
neuron'): registered, it trains through autograd over its step function, a second process finds it
by its import path (as a grid's or a worker's `mdcsan train` does), the run resumes exactly, and
`mdcsan energy` counts its updates."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import torch
from torch import Tensor

import mdcsan
from mdcsan.analysis.energy import energy_table
from mdcsan.config import TrainConfig, train_flags
from mdcsan.neurons import NeuronKind, NeuronLayer, Ops, Param
from mdcsan.neurons.surrogates import RECT, Surrogate


class ToyState(NamedTuple):
    v: Tensor
    spikes: Tensor


class Toy(NeuronLayer):
    """Leaky integrate-and-fire with a subtractive reset: ``V = leak V - V_th O + x``."""

    kind = "toy"
    State = ToyState

    def __init__(self, leak: float = 0.9, threshold: float = 0.5, surrogate: Surrogate = RECT) -> None:
        super().__init__(threshold, surrogate)
        self.leak = leak

    def step(self, x: Tensor, state: ToyState, gradient: bool = True) -> tuple[Tensor, ToyState]:
        v = self.leak * state.v - self.threshold * state.spikes + x
        o = self.fire(v, gradient)
        return o, ToyState(v, o)


TOY = NeuronKind(Toy, "leaky integrate-and-fire with a subtractive reset",
                 params={"leak": Param(0.9, "the membrane potential's decay per step")}, ops=Ops(mac=1, ac=1))

SETTINGS = {"env": "Pendulum-v1", "actor": "mdc-san", "neuron_options": {"leak": 0.8}, "seeds": [0, 1],
            "total_steps": 200, "start_steps": 50, "eval_every": 100, "eval_episodes": 1, "batch_size": 16,
            "buffer_size": 300, "log_every": 50, "progress": False}


def rows(path: Path, drop: str) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [{k: v for k, v in r.items() if k != drop} for r in csv.DictReader(f)]


def tensors(state: dict, prefix: str = "") -> dict[str, Tensor]:
    out = {}
    for key, value in state.items():
        if isinstance(value, dict):
            out.update(tensors(value, f"{prefix}{key}/"))
        elif isinstance(value, Tensor):
            out[f"{prefix}{key}"] = value
    return out


def test_a_neuron_of_ones_own_trains_resumes_exactly_and_reports_its_energy(tmp_path):
    mdcsan.register_neuron(TOY)
    whole = mdcsan.train_run(run_dir=tmp_path / "whole", neuron="toy", **SETTINGS)
    # the first half in another process, which finds the kind by its import path, then resumed here
    split = tmp_path / "split"
    first = TrainConfig(**{**SETTINGS, "neuron": f"{__name__}:TOY", "total_steps": 100})
    path = os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])
    subprocess.run([sys.executable, "-m", "mdcsan.cli", "train", *train_flags(first), "--run-dir", str(split)],
                   check=True, env={**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"})
    mdcsan.train_run(resume=split, total_steps=200)

    for name, drop in (("evaluations.csv", "wall_s"), ("progress.csv", "steps_per_s"), ("firing_rates.csv", "")):
        assert rows(whole / name, drop) == rows(split / name, drop), name
    a, b = (tensors(torch.load(r / "checkpoint.pt", weights_only=True)["td3"]) for r in (whole, split))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    policy = mdcsan.load_policy(split, seed=1)
    assert policy.actor.kind is TOY and policy.actor.neurons[0].leak == 0.8
    assert policy.actor.options["neuron"] == f"{__name__}:TOY"

    table = energy_table(whole)
    neurons = 256 + 256 + 10  # two hidden layers and the output population of Pendulum's one action
    assert [r["seed"] for r in table] == [0, 1]
    for r in table:
        assert r["neuron_mac"] == r["neuron_ac"] == neurons * 5
        assert r["energy_with_updates_pj"] > r["energy_pj"] > 0
