"""Export a trained spiking actor to NIR, the Neuromorphic Intermediate Representation
(Pedersen et al., "Neuromorphic intermediate representation: a unified instruction set for
interoperable brain-inspired computing", Nature Communications 15, 8122, 2024; the ``nir`` package).

What goes on the chip and what stays on the host (one seed's policy, E = 1):

* **On-chip, as NIR nodes**: every spiking layer, as ``nir.Affine`` (the layer's weight, transposed
  to NIR's ``[out, in]``, and its bias, added at every timestep) followed by ``nir.CubaLIF`` (the
  current-based LIF neuron), chained ``input -> fc1 -> lif1 -> ... -> fc_out -> lif_out -> output``.
  The graph takes one input vector ``[K]`` per timestep (K = N * J encoder outputs) and emits the
  output population's spikes ``[M * J_out]`` per timestep; it is run for T timesteps from zero state.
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
  - the group decoder: the output spikes summed over the T steps, divided by T, one weight vector
    and bias per action dimension, then ``act_limit * tanh`` and the affine map onto the task's
    bounds. It is a read-out over the whole T-step window followed by ``tanh``, which NIR has no
    node for (and snnTorch's importer reads none of NIR's integrator nodes, ``I``, ``LI``, ``CubaLI``).

Parameter mapping (:func:`lif_to_cubalif`). mdcsan's LIF (:func:`mdcsan.neurons.lif_step`) is the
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

The 2nd-order dynamic neuron (DN) of MDC-SAN cannot be exported: its ``V^2`` term has no NIR
primitive (:func:`check_exportable`).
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

from .actors import Actor, SpikingActor
from .coding import poisson_probability, spike_trains
from .envs import to_bounds
from .errors import UserError
from .neurons import LIF, run_layer_fast
from .runs import Policy, atomic_write, load_policy, policy_path

if TYPE_CHECKING:  # nir is an optional dependency: pip install "mdcsan[nir]"
    import nir

#: The ``format`` entry of an exported graph's metadata.
NIR_FORMAT = "mdcsan-nir-1"

#: Default time step of the continuous NIR parameters, in seconds: the step at which snnTorch's
#: NIR importer discretises (``dt = 1e-4`` in ``snntorch.import_nir``).
DEFAULT_DT = 1e-4

#: What the exported graph computes on-chip and what the host does, stored in the metadata.
DESCRIPTION = (
    "On-chip (NIR nodes): per timestep, input [K] -> (Affine -> CubaLIF) per layer -> output spikes [M*J_out]; "
    "run T steps from zero state. Host (metadata 'host'): normalise the observation, population-encode it, "
    "make the T input vectors with the coding, then decode: output spike counts / T, per-action group weights "
    "and bias, act_limit * tanh, affine map onto the action bounds.")

#: The spiking actors that are exactly a chain of layers, encoder and group decoder (SpikingActor's
#: own forward pass); a subclass that adds connections or changes the read-out is refused.
FEED_FORWARD_ACTORS = ("lif-san", "mdc-san")

_PROBLEM_DN = ("its neurons are 2nd-order dynamic neurons (DN), whose V^2 term has no NIR primitive; only actors "
               "with LIF neurons can be exported (lif-san, or a spiking actor trained with --neuron lif)")


def _import_nir():
    try:
        import nir
    except ImportError:
        raise UserError("exporting to NIR needs the nir package: pip install \"mdcsan[nir]\"") from None
    return nir


def check_exportable(actor: Actor, source: str = "this actor") -> SpikingActor:
    """``actor`` if NIR can express it: a feed-forward spiking actor (:data:`FEED_FORWARD_ACTORS`)
    whose every layer is :class:`~mdcsan.neurons.LIF` with decays in [0, 1). ``source`` names it in
    the error.

    Raises:
        UserError: one line saying what cannot be exported and what can instead.
    """
    if not isinstance(actor, SpikingActor):
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: it is not a spiking network; NIR export "
                        "needs a spiking actor with LIF neurons (lif-san)")
    if actor.name not in FEED_FORWARD_ACTORS:
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: its network is more than the chain of "
                        "Affine + LIF layers with a group decoder that the export covers; export a lif-san actor")
    if actor.intra is not None or actor.readout != "rate":
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: it has intra-layer connections "
                        f"({actor.options.get('connections')}) or a voltage readout ({actor.readout}), which the "
                        "export does not cover; export a lif-san actor with --connections none --readout rate")
    kinds = {getattr(n, "kind", type(n).__name__) for n in actor.neurons}
    if kinds & {"dn", "dn-learnable"}:
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: {_PROBLEM_DN}")
    if not all(type(n) is LIF for n in actor.neurons):
        raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: its neurons ({', '.join(sorted(kinds))}) "
                        "are not mdcsan's LIF, the only neuron mapped to a NIR primitive (CubaLIF); export a lif-san "
                        "actor")
    for n in actor.neurons:
        for name in ("current_decay", "voltage_decay"):
            d = float(getattr(n, name))
            if not 0.0 <= d < 1.0:
                raise UserError(f"{source} ({actor.name}) cannot be exported to NIR: its LIF {name} is {d}, but "
                                "NIR's CubaLIF needs a decay in [0, 1) (a finite time constant)")
    return actor


def lif_to_cubalif(neuron: LIF, size: int, dt: float = DEFAULT_DT) -> nir.CubaLIF:
    """The ``nir.CubaLIF`` of ``size`` neurons whose forward-Euler step at ``dt`` seconds is
    ``neuron``'s discrete update (module docstring): every parameter an array ``[size]`` (float64)."""
    nir = _import_nir()
    dc, dv = float(neuron.current_decay), float(neuron.voltage_decay)
    tau_syn, tau_mem = dt / (1.0 - dc), dt / (1.0 - dv)

    def full(x: float) -> np.ndarray:
        return np.full(size, x, dtype=np.float64)

    return nir.CubaLIF(tau_syn=full(tau_syn), tau_mem=full(tau_mem), r=full(tau_mem / dt), v_leak=full(0.0),
                       v_threshold=full(float(neuron.threshold)), v_reset=full(0.0), w_in=full(tau_syn / dt))


def cubalif_decays(node: nir.CubaLIF, dt: float = DEFAULT_DT) -> dict[str, np.ndarray]:
    """The inverse of :func:`lif_to_cubalif`: the discrete ``current_decay``, ``voltage_decay`` and
    the input and membrane gains ``(dt/tau_syn) w_in`` and ``(dt/tau_mem) r`` (1 for an mdcsan
    export), each ``[n]``, of a CubaLIF node stepped by forward Euler at ``dt``."""
    return {"current_decay": 1.0 - dt / node.tau_syn, "voltage_decay": 1.0 - dt / node.tau_mem,
            "input_gain": dt / node.tau_syn * node.w_in, "membrane_gain": dt / node.tau_mem * node.r}


def _as_array(x: Any, dtype=np.float32) -> np.ndarray:
    return np.asarray(x.detach().cpu().numpy() if isinstance(x, Tensor) else x, dtype=dtype)


def to_nir(policy: Policy, dt: float = DEFAULT_DT, source: str = "this policy", obs_var: np.ndarray | None = None,
           eps: float | None = None) -> nir.NIRGraph:
    """The NIR graph of ``policy``'s one-seed spiking actor, with the host-side steps and the
    normalisation statistics as its ``metadata`` (module docstring; keys in :class:`NIRHost`).

    The normalisation is stored as ``mean`` and ``inv_std`` ``[N]`` (float32, what
    :meth:`~mdcsan.runs.Policy.normalize` multiplies by), and, when given, the running variance
    ``obs_var`` ``[N]`` and ``eps`` it came from (``inv_std = 1 / sqrt(var + eps)``).

    Nodes: ``input`` ``[K]``, then per layer l ``fc_{l}`` (``nir.Affine``, weight ``[out, in]``
    float32, bias ``[out]``) and ``lif_{l}`` (``nir.CubaLIF``, ``[out]``), the last pair named
    ``fc_out`` / ``lif_out``, then ``output`` ``[M * J_out]``.

    Raises:
        UserError: the actor cannot be expressed in NIR (:func:`check_exportable`), or ``dt`` is not
            a positive number.
    """
    nir = _import_nir()
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise UserError(f"the NIR time step must be a positive number of seconds, got {dt!r}")
    actor = check_exportable(policy.actor, source)
    if actor.n_seeds != 1:
        raise UserError(f"{source} holds {actor.n_seeds} seeds; export one seed's policy")
    n_layers = len(actor.layers)
    nodes: dict[str, Any] = {"input": nir.Input(input_type={"input": np.array([actor.layers[0].in_features])})}
    edges: list[tuple[str, str]] = []
    prev = "input"
    for i, (layer, neuron) in enumerate(zip(actor.layers, actor.neurons)):
        tag = "out" if i == n_layers - 1 else str(i + 1)
        w = _as_array(layer.weight[0]).T.copy()  # [in, out] -> NIR's [out, in]
        b = _as_array(layer.bias[0, 0])
        nodes[f"fc_{tag}"] = nir.Affine(weight=w, bias=b)
        nodes[f"lif_{tag}"] = lif_to_cubalif(neuron, layer.out_features, dt)
        edges += [(prev, f"fc_{tag}"), (f"fc_{tag}", f"lif_{tag}")]
        prev = f"lif_{tag}"
    nodes["output"] = nir.Output(output_type={"output": np.array([actor.layers[-1].out_features])})
    edges.append((prev, "output"))

    first = actor.neurons[0]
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
    metadata = {
        "format": NIR_FORMAT,
        "description": DESCRIPTION,
        "dt": float(dt),
        "timesteps": int(actor.timesteps),
        "neuron": {"model": "lif", "current_decay": float(first.current_decay),
                   "voltage_decay": float(first.voltage_decay), "threshold": float(first.threshold),
                   "update": "C = current_decay C + x; V = voltage_decay V (1 - O) + C; O = V > threshold; "
                             "zero state at t = 1"},
        "host": {
            "normalization": {"obs_norm": policy.obs_norm, "mean": _as_array(policy.mean),
                              "inv_std": _as_array(policy.inv_std), "clip": float(policy.clip),
                              **({} if obs_var is None else {"var": np.asarray(obs_var, np.float64)}),
                              **({} if eps is None else {"eps": float(eps)}),
                              "formula": "clip: clip((o - mean) * inv_std, -clip, clip), inv_std = 1 / sqrt(var + eps) "
                                         "in float64 rounded to float32; running: the same without the clip; none: o"},
            "encoder": encoder,
            "coding": {"kind": actor.coding, "det_threshold": float(actor.det_threshold), "formula": coding_formula},
            "decoder": {"weight": _as_array(actor.decoder.weight[0]), "bias": _as_array(actor.decoder.bias[0, 0]),
                        "act_limit": float(actor.act_limit), "act_low": np.asarray(policy.act_low, np.float64),
                        "act_high": np.asarray(policy.act_high, np.float64),
                        "formula": "fr = output spike counts / T, [M, J_out]; a_m = act_limit tanh(weight_m . fr_m "
                                   "+ bias_m); action = act_low + (a / act_limit + 1) / 2 (act_high - act_low)"},
        },
        "source": {"env": policy.env_id, "seed": int(policy.seed), "actor": actor.name,
                   "actor_config": json.dumps(actor.config, sort_keys=True), "mdcsan": _version()},
    }
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=metadata)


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
    (:func:`read_nir`). An existing ``out`` is replaced.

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
    policy = load_policy(run_dir, seed)
    file = Path(run_dir) if Path(run_dir).is_file() else policy_path(run_dir, policy.seed)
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
        UserError: the file is missing, not a NIR file, or not written by :func:`export_nir`.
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
    ``poi``), T timesteps, M = act_dim, J_out output neurons per action dimension.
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
    weight: np.ndarray  # [M, J_out]
    bias: np.ndarray  # [M]
    act_limit: float
    act_low: np.ndarray  # [M]
    act_high: np.ndarray  # [M]

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> NIRHost:
        host = meta["host"]
        norm, enc, cod, dec = host["normalization"], host["encoder"], host["coding"], host["decoder"]
        gaussian = str(enc["kind"]) == "gaussian-population"
        return cls(
            timesteps=int(meta["timesteps"]), obs_norm=str(norm["obs_norm"]),
            mean=np.asarray(norm["mean"], np.float32), inv_std=np.asarray(norm["inv_std"], np.float32),
            clip=float(norm["clip"]), coding=str(cod["kind"]),
            det_threshold=float(cod["det_threshold"]),
            mu=np.asarray(enc["mu"], np.float32) if gaussian else None,
            sigma=np.asarray(enc["sigma"], np.float32) if gaussian else None,
            weight=np.asarray(dec["weight"], np.float32), bias=np.asarray(dec["bias"], np.float32),
            act_limit=float(dec["act_limit"]), act_low=np.asarray(dec["act_low"], np.float64),
            act_high=np.asarray(dec["act_high"], np.float64))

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

    def decode(self, output_spikes: Tensor | np.ndarray) -> np.ndarray:
        """The output layer's spikes ``[T, B, M * J_out]`` -> actions ``[B, M]`` in the task's bounds."""
        spikes = torch.as_tensor(np.asarray(output_spikes, np.float32))
        fr = spikes.mean(dim=0)  # [B, M * J_out]
        m, j = self.weight.shape
        groups = fr.reshape(fr.shape[0], m, j)
        a = (groups * torch.from_numpy(self.weight)).sum(-1) + torch.from_numpy(self.bias)
        a = (self.act_limit * torch.tanh(a)).numpy()
        return to_bounds(a.astype(np.float64) / self.act_limit, self.act_low, self.act_high)


def reference_spikes(actor: SpikingActor, obs: Tensor, generator: torch.Generator | None = None
                     ) -> tuple[Tensor, Tensor]:
    """mdcsan's own forward pass of a one-seed spiking actor on normalised observations ``obs``
    ``[B, N]``, layer by layer as :meth:`SpikingActor.forward_with_stats`: the input of every step
    ``[T, B, K]`` and the output layer's spikes ``[T, B, M * J_out]``."""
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
            spikes = run_layer_fast(neuron, syn, t, constant)
            if i + 1 < len(actor.layers):
                syn = actor.layers[i + 1](spikes.reshape(1, t * b, -1)).view(1, t, b, -1)
                constant = False
    return inputs[0], spikes[0]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-nir", help="write a trained spiking actor as a NIR graph (neuromorphic hardware)",
        description="Write one seed's trained spiking actor (LIF neurons: lif-san, or an imported PopSAN actor) as a "
        "NIR file (HDF5; the nir package reads it, and snnTorch, Norse, Lava-DL, Rockpool, Sinabs, Spyx import it): "
        "its layers as Affine + CubaLIF nodes, with the discrete LIF decays turned into CubaLIF time constants for "
        "the time step --dt. Observation normalisation, the population encoder, the input coding and the group "
        "decoder run on the host; their parameters and the run's observation statistics are the file's metadata.")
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
    print(f"wrote {args.out}: seed {meta['source']['seed']} of {args.run_dir} ({meta['source']['actor']}, "
          f"{meta['host']['coding']['kind']} coding), {layers} layers of Affine + CubaLIF, dt = {meta['dt']:g} s, "
          f"T = {meta['timesteps']} steps per action; normalisation, encoder and decoder run on the host "
          "(the file's metadata)")
    return 0
