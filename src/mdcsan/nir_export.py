"""Export a trained spiking actor to NIR, the Neuromorphic Intermediate Representation
(Pedersen et al., "Neuromorphic intermediate representation: a unified instruction set for
interoperable brain-inspired computing", Nature Communications 15, 8122, 2024; the ``nir`` package).

What goes on the chip and what stays on the host (one seed's policy, E = 1):

* **On-chip, as NIR nodes**: every spiking layer, as ``nir.Affine`` (the layer's weight, transposed
  to NIR's ``[out, in]``, and its bias, added at every timestep) followed by ``nir.CubaLIF`` (the
  current-based LIF neuron), chained ``input -> fc1 -> lif1 -> ... -> fc_out -> lif_out -> output``.
  The graph takes one input vector ``[K]`` per timestep (K = N * J encoder outputs) and emits the
  output population's spikes ``[M * J_out]`` per timestep (with a voltage readout: the integrators'
  voltages ``[M]``, below); it is run for T timesteps from zero state.
* **On-chip, the intra-layer term** of ILC-SAN's output populations (docs/design.md,
  'ILC-SAN: intra-layer connections'; any spiking actor with ``connections`` other than ``none``),
  ``J_t = blockdiag(W) O_{t-1} + beta`` with ``O_0 = 0``, added to the output layer's synaptic
  input at every step t = 1..T:

  - ``W`` (masked as the actor uses it: the diagonal zeroed for ``no-self`` / ``lateral``, a
    diagonal for ``self`` / ``no-lateral``, :meth:`~mdcsan.actors.IntraLayer.matrix`) is the
    ``nir.Linear`` node ``rec_out``, the block-diagonal ``[M J_out, M J_out]`` matrix in NIR's
    ``[out, in]`` layout (``weight[m J + j, m J + k]`` = from neuron k to neuron j of population m),
    on the cycle ``lif_out -> rec_out -> lif_out``. A NIR node sums the edges into it, so
    ``lif_out``'s input is ``fc_out + rec_out``. A time-stepped simulator can only run a cycle
    through a spiking node with the spikes of the previous step (a spike is known only after the
    step's membrane update; in continuous time it acts just after it fires), which is the one-step
    delay of ``O_{t-1}``, and at the first step the cycle carries zeros, ``O_0 = 0``: nirtorch's
    interpreter does exactly this (it keeps ``rec_out``'s output of the previous step, zeros at
    the start), as does the reference interpreter of ``tests/test_nir.py``. No ``nir.Delay`` node
    is added: it would delay by one step more in such simulators.
  - ``beta``, the same at every step t = 1..T, step 1 included (docs/design.md,
    'ILC-SAN: intra-layer connections'), is folded into ``fc_out``'s bias (``b_out + beta``,
    float32). A bias on ``rec_out`` instead would be lost at step 1 in simulators that feed a
    cycle zeros before its first evaluation (nirtorch does).
  - Kinds without weights (``bias``) have no cycle; kinds without beta (``no-bias``, ``lateral``,
    ``self``) leave ``fc_out``'s bias as it is.
* **On-chip, a voltage readout** (``readout`` ``last``, ``mean`` or ``signed-max``;
  docs/design.md, 'ILC-SAN: non-spiking readout'): the group decoder of each step's spikes
  ``I_t,m = D_m . O_t,m + d_m`` as ``nir.Affine`` ``fc_readout`` (weight ``[M, M J_out]``,
  block-structured: row m holds ``D_m`` in columns ``m J .. m J + J - 1``, bias ``d`` ``[M]``),
  then the M non-spiking integrators ``u_t = lambda u_{t-1} + I_t``, ``u_0 = 0``
  (``readout_decay`` lambda) as node ``readout``: ``nir.I`` (``dv/dt = r I``) with ``r = 1 / dt``
  for lambda = 1 (ILC-SAN's default), else ``nir.LI`` (``tau dv/dt = (v_leak - v) + r I``) with
  ``tau = dt / (1 - lambda)``, ``r = tau / dt``, ``v_leak = 0``; the forward-Euler step at ``dt``
  is then ``u' = u + I`` and ``u' = lambda u + I`` exactly. The integrators take the spikes of the
  same step (a feed-forward edge, like the edges between the layers), and ``u_t`` is the graph's
  output at step t. ``lambda`` outside [0, 1] is refused (no finite positive time constant).
* **Host side, as the file's metadata** (``graph.metadata``; :class:`NIRHost` implements it):

  - observation normalisation (``obs_norm``: ``clip((o - mean) / sqrt(var + eps), -clip, clip)``,
    the same without the clip, or none), with the run's statistics;
  - the population encoder (Gaussian receptive fields, Eq. 1: ``exp(-(s - mu)^2 / (2 sigma^2))``),
    which NIR has no primitive for (no exponential of a squared distance);
  - the input coding: ``pop`` feeds the graded activity itself at every step (a graded-spike
    input); ``pop-det`` is an integrate-and-fire unit with a *subtractive* reset
    (``P += a; s = P > th; P -= s * th``, Eqs. 4-5), while NIR's ``IF`` resets *to* ``v_reset``, so
    the residual ``P - th`` that the code carries over would be lost; ``pop-uni``, ``pop-poi`` and
    ``poi`` draw random numbers, which no NIR node does;
  - ``rate`` readout: the group decoder, the output spikes summed over the T steps, divided by T,
    one weight vector and bias per action dimension, then ``act_limit * tanh`` and the affine map
    onto the task's bounds. It is a read-out over the whole T-step window followed by ``tanh``, which
    NIR has no node for;
  - voltage readouts: the statistic of the T output voltages ``u_1..u_T`` (``last``: ``u_T``;
    ``mean``: their mean; ``signed-max``: the ``u_t`` of largest ``|u_t|``, the first such t, sign
    kept), a choice over the window that no NIR node makes, then ``act_limit * tanh`` and the bounds.

Parameter mapping (each neuron kind's :attr:`~mdcsan.neurons.NeuronKind.nir`; for LIF
:func:`~mdcsan.neurons.lif.lif_to_cubalif`). mdcsan's LIF (:func:`mdcsan.neurons.lif_step`) is the
discrete update ``C = d_c C + x; V = d_v V (1 - O) + C; O = V > V_th`` from zero state. NIR's CubaLIF
is continuous: ``tau_syn dI/dt = -I + w_in S``, ``tau_mem dv/dt = (v_leak - v) + r I``, spike when
``v > v_threshold``, then ``v = v_reset``. Its forward-Euler step at time step ``dt``, the current
updated first and the membrane integrating the new current, is
``I' = (1 - dt/tau_syn) I + (dt/tau_syn) w_in S`` and ``v' = (1 - dt/tau_mem) v + (dt/tau_mem) r I'``,
which is the discrete LIF exactly with

    tau_syn = dt / (1 - d_c),  w_in = tau_syn / dt,  tau_mem = dt / (1 - d_v),  r = tau_mem / dt,
    v_leak = 0,  v_threshold = V_th,  v_reset = 0,

(``d_c = 0.5, d_v = 0.75, dt = 1e-4 s`` give ``tau_syn = 0.2 ms, w_in = 2, tau_mem = 0.4 ms,
r = 4``). The hard reset matches because a neuron that fired is set to 0 and then leaks
``d_v * 0``, which is what ``d_v V (1 - O)`` gives. The default ``dt`` is 1e-4 s, the step at which
snnTorch's ``import_from_nir`` discretises every NIR neuron (its ``snn.Synaptic`` with
``alpha = 1 - dt/tau_syn``, ``beta = 1 - dt/tau_mem``, reset to zero without delay, the input
current scaled by ``w_in dt / tau_syn = 1``): a graph exported at that step runs in snnTorch with
exactly mdcsan's spikes (``tests/test_nir.py``). The discrete constants are in the metadata too
(``neuron``), for simulators that discretise differently.

The intra-layer term enters ``lif_out`` through the same input ``S`` as ``fc_out`` (a node sums its
edges), so the input gain ``(dt/tau_syn) w_in = 1`` passes ``W O_{t-1}`` into the current unscaled:
``C_t = d_c C_{t-1} + W_out O2_t + b_out + beta + W O_{t-1}`` (docs/design.md,
'ILC-SAN: intra-layer connections' and 'ILC-SAN: order of operations in a timestep').

What was checked (``tests/test_nir.py``): the feed-forward files in snnTorch's own importer, spike
for spike. snnTorch 1.0.0's ``import_from_nir`` reads neither the integrator nodes (no mapping for
``I``, ``LI``, ``CubaLI``) nor the recurrent edge (its rewrite of a LIF <-> Linear cycle into a
subgraph fails in nirtorch 2.6), so files with intra-layer weights or a voltage readout are run by
a reference interpreter of NIR's continuous equations at forward Euler, written in the test
without mdcsan's actor code, and their spiking part (the cycle included) by snnTorch's neurons
wired by nirtorch's interpreter without that rewrite.

A kind without a NIR mapping cannot be exported, and its kind says why (:func:`check_exportable`):
the 2nd-order dynamic neuron (DN) of MDC-SAN, whose ``V^2`` term has no NIR primitive.
"""

from __future__ import annotations

import argparse
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from .actors import CONNECTIONS, Actor, SpikingActor
from .coding import poisson_probability, spike_trains, voltage_readout
from .envs import to_bounds
from .errors import UserError
from .neurons import NEURONS, run_layer_fast
from .runs import Policy, atomic_write, load_policy, policy_path

if TYPE_CHECKING:  # nir is an optional dependency: pip install -e ".[nir]" in the checkout
    import nir

#: The ``format`` entry of an exported graph's metadata.
NIR_FORMAT = "mdcsan-nir-1"

#: Default time step of the continuous NIR parameters, in seconds: the step at which snnTorch's
#: NIR importer discretises (``dt = 1e-4`` in ``snntorch.import_nir``).
DEFAULT_DT = 1e-4

#: What the exported graph computes on-chip and what the host does, stored in the metadata (the
#: parts in braces depend on the actor: :func:`_description`).
DESCRIPTION = (
    "On-chip (NIR nodes): per timestep, input [K] -> (Affine -> CubaLIF) per layer{intra} -> {output}; "
    "run T steps from zero state. Host (metadata 'host'): normalise the observation, population-encode it, "
    "make the T input vectors with the coding, then {decode}, act_limit * tanh, affine map onto the action "
    "bounds.")

def _import_nir():
    try:
        import nir
    except ImportError:
        raise UserError("exporting to NIR needs the nir package: "
                        "pip install -e \".[nir]\" in the mdcsan checkout") from None
    return nir


def check_dt(dt: float) -> None:
    """Raise :class:`UserError` unless ``dt``, the NIR time step, is a positive number of seconds."""
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise UserError(f"the NIR time step must be a positive number of seconds, got {dt!r}")


def check_exportable(actor: Actor, source: str = "this actor") -> SpikingActor:
    """``actor`` if NIR can express it: a spiking actor whose forward pass is
    :class:`~mdcsan.actors.SpikingActor`'s own (encoder, a chain of layers, the intra-layer term
    of the output layer, the readout), whose neuron kind has a NIR mapping
    (:attr:`~mdcsan.neurons.NeuronKind.nir`) that takes its parameters (a LIF's decays in [0, 1)),
    and, with a voltage readout, whose ``readout_decay`` lies in [0, 1]. ``source`` names it in the
    error.

    Raises:
        UserError: one line saying what cannot be exported and what can instead.
    """
    if not isinstance(actor, SpikingActor):
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: it is not a spiking network; NIR export "
                        "needs a spiking actor with LIF neurons (lif-san)")
    if any(getattr(type(actor), m) is not getattr(SpikingActor, m) for m in ("pre_action", "decode")):
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: its network is more than the chain of "
                        "Affine + LIF layers, intra-layer term and readout that the export covers; export a lif-san "
                        "or ilc-san actor")
    kind = actor.kind
    if kind.nir is None:
        exported = [k.name for k in NEURONS.values() if k.nir is not None]
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: {kind.nir_reason}; export a spiking "
                        f"actor whose neurons NIR expresses, {', '.join(exported)} (lif-san, or --neuron "
                        f"{exported[0]})")
    for n in actor.neurons:
        problem = kind.nir.problem(n)
        if problem:
            raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: {problem}")
    if actor.readout != "rate" and not 0.0 <= actor.readout_decay <= 1.0:
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: its readout_decay is "
                        f"{actor.readout_decay}, but NIR's integrators need a decay in [0, 1] (I for 1, LI with a "
                        "finite positive time constant below 1)")
    return actor


def _as_array(x: Any, dtype=np.float32) -> np.ndarray:
    return np.asarray(x.detach().cpu().numpy() if isinstance(x, Tensor) else x, dtype=dtype)


def intra_layer_terms(actor: SpikingActor) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The intra-layer term ``J_t = blockdiag(W) O_{t-1} + beta`` of a one-seed actor's output
    layer (docs/design.md, 'ILC-SAN: intra-layer connections') as the export writes it: the
    effective block-diagonal weights ``[n, n]`` (float32, n = M * J_out, NIR's ``[out, in]``:
    ``[m J + j, m J + k]`` from neuron k to neuron j of population m; masks applied,
    :meth:`~mdcsan.actors.IntraLayer.matrix`) and beta ``[n]`` (float32); either is ``None`` where
    the actor's :data:`~mdcsan.actors.CONNECTIONS` kind has none (both for ``none``)."""
    intra = actor.intra
    if intra is None:
        return None, None
    with torch.no_grad():
        blocks = intra.matrix()  # [1, M, J, J] or None
        matrix = None if blocks is None else _as_array(torch.block_diag(*blocks[0]))
    beta = None if intra.bias is None else _as_array(intra.bias[0, 0])
    return matrix, beta


def decoder_matrix(actor: SpikingActor) -> tuple[np.ndarray, np.ndarray]:
    """The group decoder ``I_m = D_m . O_m + d_m`` (docs/design.md, 'ILC-SAN: non-spiking
    readout') as one affine map on all output spikes: weight ``[M, M * J_out]`` (row m holds
    ``D_m`` in columns ``m J .. m J + J - 1``, zeros elsewhere) and bias ``[M]``, float32."""
    d = _as_array(actor.decoder.weight[0])  # [M, J]
    m, j = d.shape
    w = np.zeros((m, m * j), dtype=np.float32)
    for k in range(m):
        w[k, k * j:(k + 1) * j] = d[k]
    return w, _as_array(actor.decoder.bias[0, 0])


def integrator_node(decay: float, size: int, dt: float = DEFAULT_DT) -> nir.I | nir.LI:
    """The NIR node of ``size`` non-spiking integrators ``u_t = decay u_{t-1} + I_t``
    (docs/design.md, 'ILC-SAN: non-spiking readout') whose forward-Euler step at ``dt`` is that
    update exactly: ``nir.I`` (``dv/dt = r I``) with ``r = 1 / dt`` for ``decay`` 1, else
    ``nir.LI`` (``tau dv/dt = (v_leak - v) + r I``) with ``tau = dt / (1 - decay)``,
    ``r = tau / dt``, ``v_leak = 0``; every parameter ``[size]`` (float64). ``decay`` must be in
    [0, 1] (:func:`check_exportable`)."""
    nir = _import_nir()
    if not 0.0 <= decay <= 1.0:
        raise ValueError(f"an integrator decay must be in [0, 1], got {decay}")
    if decay == 1.0:
        return nir.I(r=np.full(size, 1.0 / dt))
    tau = dt / (1.0 - decay)
    return nir.LI(tau=np.full(size, tau), r=np.full(size, tau / dt), v_leak=np.zeros(size))


def integrator_decay(node: nir.I | nir.LI, dt: float = DEFAULT_DT) -> dict[str, np.ndarray]:
    """The inverse of :func:`integrator_node`: the discrete ``decay`` and the input gain (1 for an
    mdcsan export), each ``[n]``, of an ``I`` or ``LI`` node stepped by forward Euler at ``dt``."""
    if hasattr(node, "tau"):
        return {"decay": 1.0 - dt / node.tau, "input_gain": dt / node.tau * node.r}
    return {"decay": np.ones_like(node.r), "input_gain": dt * node.r}


def to_nir(policy: Policy, dt: float = DEFAULT_DT, source: str = "this policy", obs_var: np.ndarray | None = None,
           eps: float | None = None) -> nir.NIRGraph:
    """The NIR graph of ``policy``'s one-seed spiking actor, with the host-side steps and the
    normalisation statistics as its ``metadata`` (module docstring; keys in :class:`NIRHost`).

    The normalisation is stored as ``mean`` and ``inv_std`` ``[N]`` (float32, what
    :meth:`~mdcsan.runs.Policy.normalize` multiplies by), and, when given, the running variance
    ``obs_var`` ``[N]`` and ``eps`` it came from (``inv_std = 1 / sqrt(var + eps)``).

    Nodes: ``input`` ``[K]``, then per layer l ``fc_{l}`` (``nir.Affine``, weight ``[out, in]``
    float32, bias ``[out]``) and ``lif_{l}`` (``nir.CubaLIF``, ``[out]``), the last pair named
    ``fc_out`` / ``lif_out`` (``fc_out``'s bias plus the intra-layer beta, if any); with
    intra-layer weights ``rec_out`` (``nir.Linear`` ``[n, n]``) on the cycle ``lif_out -> rec_out
    -> lif_out``; with a voltage readout ``fc_readout`` (``nir.Affine`` ``[M, n]``) and
    ``readout`` (``nir.I`` or ``nir.LI`` ``[M]``) after ``lif_out``; then ``output``: the spikes
    ``[n]`` (``rate``) or the integrators' voltages ``[M]``. Edges in that order (module docstring).

    Raises:
        UserError: the actor cannot be expressed in NIR (:func:`check_exportable`), or ``dt`` is not
            a positive number.
    """
    nir = _import_nir()
    check_dt(dt)
    actor = check_exportable(policy.actor, source)
    if actor.n_seeds != 1:
        raise UserError(f"{source} holds {actor.n_seeds} seeds; export one seed's policy")
    n_layers = len(actor.layers)
    nodes: dict[str, Any] = {"input": nir.Input(input_type={"input": np.array([actor.layers[0].in_features])})}
    edges: list[tuple[str, str]] = []
    prev = "input"
    recurrent, beta = intra_layer_terms(actor)
    mapping = actor.kind.nir
    assert mapping is not None  # check_exportable
    for i, (layer, neuron) in enumerate(zip(actor.layers, actor.neurons, strict=True)):
        tag = "out" if i == n_layers - 1 else str(i + 1)
        w = _as_array(layer.weight[0]).T.copy()  # type: ignore[index]  # [in, out] -> NIR's [out, in]
        b = _as_array(layer.bias[0, 0])  # type: ignore[index]  # nn.Module attribute
        if tag == "out" and beta is not None:
            b = b + beta  # J_t's beta, at every step t = 1..T (docs/design.md, 'ILC-SAN: intra-layer connections')
        node, gain = mapping.node(neuron, layer.out_features, dt)  # type: ignore[arg-type]  # an int
        if gain != 1.0:  # the node takes its input scaled: the edges into it carry the scale
            w, b = (gain * w).astype(np.float32), (gain * b).astype(np.float32)
            if tag == "out" and recurrent is not None:
                recurrent = (gain * recurrent).astype(np.float32)
        nodes[f"fc_{tag}"] = nir.Affine(weight=w, bias=b)
        nodes[f"lif_{tag}"] = node
        edges += [(prev, f"fc_{tag}"), (f"fc_{tag}", f"lif_{tag}")]
        prev = f"lif_{tag}"
    if recurrent is not None:  # J_t's W O_{t-1}: a cycle, simulated with the previous step's spikes
        nodes["rec_out"] = nir.Linear(weight=recurrent)
        edges += [("lif_out", "rec_out"), ("rec_out", "lif_out")]
    if actor.readout == "rate":
        out_size = actor.layers[-1].out_features
    else:  # I_t = D O_t + d into integrators u_t = decay u_{t-1} + I_t (docs/design.md, 'ILC-SAN: non-spiking readout')
        dw, db = decoder_matrix(actor)
        nodes["fc_readout"] = nir.Affine(weight=dw, bias=db)
        nodes["readout"] = integrator_node(actor.readout_decay, actor.act_dim, dt)
        edges += [("lif_out", "fc_readout"), ("fc_readout", "readout")]
        prev, out_size = "readout", actor.act_dim  # type: ignore[assignment]  # nn.Module attribute
    nodes["output"] = nir.Output(output_type={"output": np.array([out_size])})
    edges.append((prev, "output"))

    if actor.encoder is None:
        encoder: dict[str, Any] = {"kind": "poisson-probability", "clip": 3.0,
                                   "formula": "a = clamp((s + clip) / (2 clip), 0, 1)"}
    else:
        encoder = {"kind": "gaussian-population", "mu": _as_array(actor.encoder.mu[0]),
                   "sigma": _as_array(actor.encoder.sigma[0]),
                   "formula": "a[i*J + j] = exp(-0.5 (s_i - mu_ij)^2 / sigma_ij^2)"}
    coding_formula = {
        "pop": "I_t = a at every step t (graded input)",
        "pop-det": "P = 0; per step: P += a; I_t = P > det_threshold; P -= I_t * det_threshold",
        "pop-uni": "I_t = a > U, U ~ U[0, 1) per step",
        "pop-poi": "I_t ~ Bernoulli(a) per step",
        "poi": "I_t ~ Bernoulli(a) per step",
    }[actor.coding]
    kind = actor.intra.kind if actor.intra is not None else "none"
    metadata = {
        "format": NIR_FORMAT,
        "description": _description(actor),
        "dt": float(dt),
        "timesteps": int(actor.timesteps),
        "neuron": mapping.metadata(list(actor.neurons)),
        "connections": {"kind": kind, "recurrent_edge": "rec_out" if recurrent is not None else "",
                        "bias_in_fc_out": "yes" if beta is not None else "no",
                        "formula": _connections_formula(recurrent is not None, beta is not None)},
        "host": {
            "normalization": {"obs_norm": policy.obs_norm, "mean": _as_array(policy.mean),
                              "inv_std": _as_array(policy.inv_std), "clip": float(policy.clip),
                              **({} if obs_var is None else {"var": np.asarray(obs_var, np.float64)}),
                              **({} if eps is None else {"eps": float(eps)}),
                              "formula": "clip: clip((o - mean) * inv_std, -clip, clip), inv_std = 1 / sqrt(var + eps) "
                                         "in float64 rounded to float32; running: the same without the clip; none: o"},
            "encoder": encoder,
            "coding": {"kind": actor.coding, "det_threshold": float(actor.det_threshold), "formula": coding_formula},
            "decoder": _decoder_metadata(policy, actor),
        },
        "source": {"env": policy.env_id, "seed": int(policy.seed), "actor": actor.name,
                   "actor_config": json.dumps(actor.config, sort_keys=True), "mdcsan": _version()},
    }
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=metadata)


def _connections_formula(weights: bool, bias: bool) -> str:
    """How the graph holds the intra-layer term ``J_t`` (metadata ``connections.formula``;
    docs/design.md, 'ILC-SAN: intra-layer connections')."""
    if not (weights or bias):
        return "none: J_t = 0"
    term = " + ".join((["W O_out_(t-1)"] if weights else []) + (["beta"] if bias else []))
    where = ((["W is node rec_out on the cycle lif_out -> rec_out -> lif_out, which carries the previous step's "
               "spikes (zeros at t = 1)"] if weights else [])
             + (["beta is added to fc_out's bias (every step, t = 1 included)"] if bias else []))
    return f"output layer's input: fc_out(O2_t) + J_t, J_t = {term}, O_out_0 = 0; {'; '.join(where)}"


def _description(actor: SpikingActor) -> str:
    """:data:`DESCRIPTION` for ``actor``'s intra-layer term and readout."""
    intra = ""
    if actor.intra is not None:
        weights, bias = CONNECTIONS[actor.intra.kind]
        parts = (["the output layer's input plus rec_out (Linear) of its own spikes of the previous step"]
                 if weights else []) + (["fc_out's bias holding the intra-layer beta"] if bias else [])
        intra = f", {' and '.join(parts)} ({actor.intra.kind})"
    if actor.readout == "rate":
        output, decode = "output spikes [M*J_out]", "decode: output spike counts / T, per-action group weights and bias"
    else:
        node = "I" if actor.readout_decay == 1.0 else "LI"
        output = (f"fc_readout (Affine, per-action group weights and bias) -> readout ({node}, "
                  f"u_t = {actor.readout_decay:g} u_(t-1) + I_t) -> output voltages [M]")
        decode = {"last": "take the output voltage of step T", "mean": "take the mean output voltage over the T steps",
                  "signed-max": "take the output voltage of largest magnitude over the T steps (first such step), "
                                "sign kept"}[actor.readout]
    return DESCRIPTION.format(intra=intra, output=output, decode=decode)


def _decoder_metadata(policy: Policy, actor: SpikingActor) -> dict[str, Any]:
    """The host's last step (metadata ``host.decoder``): the group decoder of the firing rates for
    ``rate``; for a voltage readout (whose decoder and integrators are graph nodes) the statistic of
    the output voltages over the T steps (docs/design.md, 'ILC-SAN: non-spiking readout'). Then
    ``act_limit * tanh`` and the bounds."""
    bounds = "action = act_low + (a / act_limit + 1) / 2 (act_high - act_low)"
    common = {"readout": actor.readout, "act_limit": float(actor.act_limit),
              "act_low": np.asarray(policy.act_low, np.float64), "act_high": np.asarray(policy.act_high, np.float64)}
    if actor.readout == "rate":
        return {**common, "weight": _as_array(actor.decoder.weight[0]), "bias": _as_array(actor.decoder.bias[0, 0]),
                "formula": "fr = output spike counts / T, [M, J_out]; a_m = act_limit tanh(weight_m . fr_m + bias_m); "
                           + bounds}
    statistic = {"last": "z = u_T", "mean": "z = (u_1 + ... + u_T) / T",
                 "signed-max": "z_m = u_t*,m with t* the first t of largest |u_t,m|"}[actor.readout]
    return {**common, "readout_decay": float(actor.readout_decay),
            "formula": f"u_t = the graph's output at step t (integrator voltages, [M], u_t = readout_decay u_(t-1) + "
                       f"D O_t + d on-chip); {statistic}; a = act_limit tanh(z); " + bounds}


def _version() -> str:
    from . import __version__

    return __version__


def nir_bytes(graph: nir.NIRGraph) -> bytes:
    """``graph`` serialised by ``nir.write`` (HDF5), in memory."""
    nir = _import_nir()
    buf = io.BytesIO()
    nir.write(buf, graph)
    return buf.getvalue()


def export_nir(run_dir: str | Path, out: str | Path, seed: int | None = None, dt: float = DEFAULT_DT) -> nir.NIRGraph:
    """Write seed ``seed``'s trained spiking actor (default: the lowest seed with a policy) of the
    run folder (or policy file) ``run_dir`` as a NIR file ``out``, atomically; returns the graph.

    The file is one HDF5 file that ``nir.read`` reads; its metadata holds the host-side steps
    and the normalisation statistics (module docstring), so it is usable on its own
    (`read_nir`). An existing ``out`` is replaced.

    Raises:
        UserError: no run folder or policy file, no policy for ``seed``, an actor NIR cannot
            express, a bad ``dt``, or ``out`` cannot be written. Nothing is written then.
    """
    out = Path(out)
    if out.is_dir():
        raise UserError(f"{out} is a folder: give the NIR file to write, e.g. {out / 'actor.nir'}")
    if not out.parent.is_dir():
        why = "is not a folder" if out.parent.exists() else "does not exist"
        raise UserError(f"cannot write {out}: {out.parent} {why}")
    check_dt(dt)  # the time step and the nir package before the policy is read
    _import_nir()
    policy = load_policy(run_dir, seed)
    file = Path(run_dir) if Path(run_dir).is_file() else policy_path(Path(run_dir), policy.seed)
    stored = torch.load(file, map_location="cpu", weights_only=True)  # load_policy has read it once already
    var, eps = stored.get("obs_var"), stored.get("eps")
    graph = to_nir(policy, dt, source=f"seed {policy.seed} of {run_dir}",
                   obs_var=None if var is None else var.numpy(), eps=None if eps is None else float(eps))
    data = nir_bytes(graph)
    try:
        atomic_write(out, lambda f: f.write(data))
    except OSError as err:
        raise UserError(f"cannot write {out}: {err.strerror or err}") from None
    return graph


def read_nir(path: str | Path) -> tuple[nir.NIRGraph, NIRHost]:
    """The graph of an exported file and its host-side steps.

    Raises:
        UserError: the file is missing, not a NIR file, or not written by `export_nir`.
    """
    nir = _import_nir()
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} does not exist: give a NIR file written by mdcsan export-nir")
    try:
        graph = nir.read(path)
    except Exception as err:  # noqa: BLE001 - h5py and nir fail in many ways on a foreign file
        raise UserError(f"{path} is not a readable NIR file ({err.__class__.__name__}: {err})") from None
    if graph.metadata.get("format") != NIR_FORMAT:
        raise UserError(f"{path} is a NIR graph without mdcsan's host-side metadata (format {NIR_FORMAT})")
    return graph, NIRHost.from_metadata(graph.metadata)


@dataclass
class NIRHost:
    """The host-side steps of an exported actor, from the graph's ``metadata`` alone.

    Shapes: B observations, N = obs_dim, J encoder neurons per dimension, K = N * J (or N for
    ``poi``), T timesteps, M = act_dim, J_out output neurons per action dimension. ``weight`` and
    ``bias`` are the group decoder of the ``rate`` readout; a voltage readout's decoder is in the
    graph (``None`` here).
    """

    timesteps: int
    obs_norm: str
    mean: np.ndarray  # [N] float32
    inv_std: np.ndarray  # [N] float32
    clip: float
    coding: str
    det_threshold: float
    mu: np.ndarray | None  # [N, J] (None for poi)
    sigma: np.ndarray | None  # [N, J]
    weight: np.ndarray | None  # [M, J_out] (rate)
    bias: np.ndarray | None  # [M] (rate)
    act_limit: float
    act_low: np.ndarray  # [M]
    act_high: np.ndarray  # [M]
    readout: str = "rate"

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> NIRHost:
        host = meta["host"]
        norm, enc, cod, dec = host["normalization"], host["encoder"], host["coding"], host["decoder"]
        gaussian = str(enc["kind"]) == "gaussian-population"
        readout = str(dec.get("readout", "rate"))  # files from before voltage readouts: rate
        rate = readout == "rate"
        return cls(
            timesteps=int(meta["timesteps"]), obs_norm=str(norm["obs_norm"]),
            mean=np.asarray(norm["mean"], np.float32), inv_std=np.asarray(norm["inv_std"], np.float32),
            clip=float(norm["clip"]), coding=str(cod["kind"]),
            det_threshold=float(cod["det_threshold"]),
            mu=np.asarray(enc["mu"], np.float32) if gaussian else None,
            sigma=np.asarray(enc["sigma"], np.float32) if gaussian else None,
            weight=np.asarray(dec["weight"], np.float32) if rate else None,
            bias=np.asarray(dec["bias"], np.float32) if rate else None,
            act_limit=float(dec["act_limit"]), act_low=np.asarray(dec["act_low"], np.float64),
            act_high=np.asarray(dec["act_high"], np.float64), readout=readout)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Raw observations ``[B, N]`` -> what the network sees ``[B, N]`` (float32), as
        :meth:`mdcsan.runs.Policy.normalize`."""
        if self.obs_norm == "none":
            return np.asarray(obs).astype(np.float32)
        z = (np.asarray(obs).astype(np.float32) - self.mean) * self.inv_std
        return np.clip(z, -self.clip, self.clip) if self.obs_norm == "clip" else z

    def stimulation(self, s: np.ndarray) -> Tensor:
        """Normalised observations ``[B, N]`` -> encoder activity ``[B, K]`` (float32 tensor)."""
        x = torch.from_numpy(np.asarray(s, np.float32))
        if self.mu is None:
            return poisson_probability(x)
        mu, sigma = torch.from_numpy(self.mu), torch.from_numpy(self.sigma)
        d = x.unsqueeze(-1) - mu  # [B, N, J]
        return torch.exp(-0.5 * d * d / (sigma * sigma)).reshape(x.shape[0], -1)

    def input_spikes(self, obs: np.ndarray, generator: torch.Generator | None = None) -> Tensor:
        """Raw observations ``[B, N]`` -> the graph's input at each step, ``[T, B, K]``: the graded
        activity for ``pop``, spikes (0/1) for the other codings (random ones from ``generator``)."""
        a = self.stimulation(self.normalize(obs))
        if self.coding == "pop":
            return a.unsqueeze(0).expand(self.timesteps, *a.shape).clone()
        return spike_trains(a.unsqueeze(0), self.coding, self.timesteps, self.det_threshold, generator)[0]

    def decode(self, output: Tensor | np.ndarray) -> np.ndarray:
        """The graph's output at every step -> actions ``[B, M]`` in the task's bounds: for ``rate``
        the output layer's spikes ``[T, B, M * J_out]`` (their rates into the group decoder); for a
        voltage readout the integrators' voltages ``[T, B, M]``, whose statistic over the T steps
        (:func:`~mdcsan.coding.voltage_readout`; docs/design.md, 'ILC-SAN: non-spiking readout')
        is the pre-tanh action."""
        out = torch.as_tensor(np.asarray(output, np.float32))
        if self.readout == "rate":
            fr = out.mean(dim=0)  # [B, M * J_out]
            m, j = self.weight.shape  # type: ignore[union-attr]  # set for the rate readout
            groups = fr.reshape(fr.shape[0], m, j)
            a = (groups * torch.from_numpy(self.weight)).sum(-1) + torch.from_numpy(self.bias)
        else:
            a = voltage_readout(out.unsqueeze(0), self.readout)[0]  # [1, T, B, M] -> [B, M]
        actions = (self.act_limit * torch.tanh(a)).numpy()
        return to_bounds(actions.astype(np.float64) / self.act_limit, self.act_low, self.act_high)


def reference_spikes(actor: SpikingActor, obs: Tensor, generator: torch.Generator | None = None
                     ) -> tuple[Tensor, Tensor]:
    """mdcsan's own forward pass of a one-seed spiking actor on normalised observations ``obs``
    ``[B, N]``, layer by layer as :meth:`SpikingActor.pre_action` (the output layer with its
    intra-layer term; docs/design.md, 'ILC-SAN: intra-layer connections'): the input of every step
    ``[T, B, K]`` and the output layer's spikes ``[T, B, M * J_out]`` (:meth:`SpikingActor.decode`
    of them is the pre-tanh action)."""
    t = actor.timesteps
    with torch.no_grad():
        a = actor.stimulation(obs.unsqueeze(0))  # [1, B, K]
        inputs = actor.input_spikes(a, generator)  # [1, T, B, K]
        b = obs.shape[0]
        if actor.coding == "pop":
            syn, constant = actor.layers[0](a), True
        else:
            syn, constant = actor.layers[0](inputs.reshape(1, t * b, -1)).view(1, t, b, -1), False
        for i, neuron in enumerate(actor.neurons):
            recurrent = None
            if i + 1 == len(actor.neurons) and actor.intra is not None:  # J_t = W O_{t-1} + beta
                syn, recurrent = actor.intra.add_bias(syn, constant), actor.intra.matrix()
            spikes = run_layer_fast(neuron, syn, t, constant, recurrent)  # type: ignore[arg-type]  # a NeuronLayer
            if i + 1 < len(actor.layers):
                syn = actor.layers[i + 1](spikes.reshape(1, t * b, -1)).view(1, t, b, -1)
                constant = False
    return inputs[0], spikes[0]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-nir", help="write a trained spiking actor as a NIR graph (neuromorphic hardware)",
        description="Write one seed's trained spiking actor (LIF neurons: lif-san, ilc-san, or an imported PopSAN "
        "actor) as a NIR file (HDF5; the nir package reads it, and snnTorch imports it, tested; Lava-DL, Rockpool, "
        "Sinabs and Spyx read NIR, not run here): its layers as Affine + CubaLIF nodes, with the discrete LIF "
        "decays turned into CubaLIF time constants for the time step --dt; intra-layer weights as a recurrent "
        "Linear edge on the output layer (their "
        "bias in its Affine); a voltage readout as an Affine into I (or LI) integrator nodes. Observation "
        "normalisation, the population encoder, the input coding and the rate decoder or the voltage statistic run "
        "on the host; their parameters and the run's observation statistics are the file's metadata.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder (or a policies/seed_K.pt file)")
    p.add_argument("--seed", type=int, default=None, help="which seed's policy (default: the lowest)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.nir", help="NIR file to write (replaced if it "
                   "exists)")
    p.add_argument("--dt", type=float, default=DEFAULT_DT,
                   help=f"time step in seconds that the CubaLIF time constants are stated for (default {DEFAULT_DT}, "
                   "the step of snnTorch's NIR import)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    graph = export_nir(args.run_dir, args.out, args.seed, args.dt)
    meta = graph.metadata
    layers = sum(1 for k in graph.nodes if k.startswith("lif_"))
    extra = ""
    if "rec_out" in graph.nodes:
        extra += ", the intra-layer weights as a recurrent Linear edge (lif_out -> rec_out -> lif_out)"
    if "readout" in graph.nodes:
        extra += f", the readout as Affine + {type(graph.nodes['readout']).__name__} integrators"
    host = "decoder" if meta["host"]["decoder"]["readout"] == "rate" else "readout statistic"
    print(f"wrote {args.out}: seed {meta['source']['seed']} of {args.run_dir} ({meta['source']['actor']}, "
          f"{meta['host']['coding']['kind']} coding), {layers} layers of Affine + CubaLIF{extra}, dt = {meta['dt']:g} "
          f"s, T = {meta['timesteps']} steps per action; normalisation, encoder and {host} run on the host "
          "(the file's metadata)")
    return 0
