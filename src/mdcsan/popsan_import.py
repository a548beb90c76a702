"""Import PopSAN's published checkpoints (Tang et al., CoRL 2020) as mdcsan run folders.

PopSAN ships an actor as two files: a PyTorch ``state_dict`` (``model.pt``) and a pickle of the
running observation statistics ``[mean, var]`` (``mean_var.p``). :func:`import_popsan` turns them
into a folder that ``mdcsan eval`` and :func:`mdcsan.load_policy` accept like any run folder: the
``lif-san`` actor with PopSAN's coding (``pop-det``, threshold 0.999) and LIF constants, its sizes
read off the tensors.

PopSAN's keys and shapes (N observation dims, J encoder neurons per dim, H_l hidden sizes, M
action dims, J_out output neurons per action dim), and where they go in our actor:

==============================  ==============  ==================================================
PopSAN key                      shape           ours (E = 1 seed)
==============================  ==============  ==================================================
encoder.mean / encoder.std      (1, N, J)       encoder.mu / encoder.sigma ``[1, N, J]``
snn.hidden_layers.l.weight      (H_l, in)       layers.l.weight ``[1, in, H_l]`` (transposed)
snn.hidden_layers.l.bias        (H_l,)          layers.l.bias ``[1, 1, H_l]``
snn.out_pop_layer.weight/.bias  (M*J_out, H_L)  layers.L.weight ``[1, H_L, M*J_out]`` / bias
decoder.decoder.weight          (M, 1, J_out)   decoder.weight ``[1, M, J_out]``
decoder.decoder.bias            (M,)            decoder.bias ``[1, 1, M]``
==============================  ==============  ==================================================

Both files are read without running code from them: the checkpoint with
``torch.load(weights_only=True)``, the statistics with :class:`NumpyOnlyUnpickler`.
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import re
import shutil
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from .actors import Actor, make_actor
from .envs import make_env, task_spec
from .errors import UserError
from .replay import NORM_EPS
from .runs import policy_path, save_policy, versions, write_json

try:
    from numpy._core.multiarray import _reconstruct
except ImportError:  # numpy < 2
    from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef]  # the same function, numpy 1's path

#: PopSAN's spiking constants (its ``ENCODER_REGULAR_VTH``, ``NEURON_VTH``, ``NEURON_CDECAY``,
#: ``NEURON_VDECAY``, ``SPIKE_PSEUDO_GRAD_WINDOW`` and ``spike_ts``) as ``lif-san`` options.
POPSAN_OPTIONS: dict[str, Any] = {
    "coding": "pop-det", "neuron": "lif", "timesteps": 5, "det_threshold": 0.999, "threshold": 0.5,
    "current_decay": 0.5, "voltage_decay": 0.75, "surrogate_width": 0.5,
}

#: PopSAN's encoders as ``--coding`` values: its deterministic one (``PopSpikeEncoderRegularSpike``,
#: what its script runs on HalfCheetah, Ant and any task name it does not know) and its Poisson one
#: (``PopSpikeEncoderPoissonSpike``, what it runs on Hopper-v3 and Walker2d-v3).
POPSAN_CODINGS = ("pop-det", "pop-poi")

#: PopSAN clips normalised observations to [-3, 3].
POPSAN_CLIP = 3.0

_HIDDEN_KEY = re.compile(r"snn\.hidden_layers\.(\d+)\.(weight|bias)")
_FIXED_KEYS = ("encoder.mean", "encoder.std", "snn.out_pop_layer.weight", "snn.out_pop_layer.bias",
               "decoder.decoder.weight", "decoder.decoder.bias")


class NumpyOnlyUnpickler(pickle.Unpickler):
    """An unpickler that can rebuild numpy arrays and nothing else.

    A pickled ``ndarray`` names exactly three globals: the array reconstructor (under
    ``numpy.core.multiarray`` when written by numpy 1, ``numpy._core.multiarray`` by numpy 2),
    ``numpy.ndarray`` and ``numpy.dtype``. Any other global (``os.system``, ``builtins.eval``,
    numpy scalars, ...) raises :class:`pickle.UnpicklingError` before it is imported.
    """

    ALLOWED: ClassVar[dict[tuple[str, str], Any]] = {
        ("numpy.core.multiarray", "_reconstruct"): _reconstruct,
        ("numpy._core.multiarray", "_reconstruct"): _reconstruct,
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
    }

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self.ALLOWED[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}: only numpy arrays are allowed") from None


@dataclass(frozen=True)
class PopSANSizes:
    """The sizes of a PopSAN actor, read off its tensors."""

    obs_dim: int  # N
    pop_size: int  # J
    hidden_sizes: tuple[int, ...]  # H_1 .. H_L
    act_dim: int  # M
    out_pop_size: int  # J_out


def _refusal_detail(err: Exception) -> str:
    """The line of a (multi-line) loading error that names what was wrong."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return next((line for line in lines if "unsupported" in line.lower()), lines[0] if lines else "")


def read_checkpoint(path: str | Path) -> dict[str, Tensor]:
    """PopSAN's actor ``state_dict`` from ``path``, loaded with ``weights_only=True``.

    Raises:
        UserError: the file is missing, is not a readable PyTorch file (e.g. truncated), holds
            objects other than tensors (e.g. pickled code, which is refused before it runs), or is
            not a mapping of parameter names to tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} does not exist: give PopSAN's actor checkpoint (e.g. model0_e100.pt)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols before refusing a file
            data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise UserError(f"{path} is not a plain PyTorch state_dict: it holds objects other than tensors, which are "
                        f"refused unloaded because loading them could run code ({_refusal_detail(err)})") from None
    except Exception as err:  # noqa: BLE001 - a damaged file can fail in many ways; all are the user's to fix
        raise UserError(f"{path} is not a readable PyTorch file ({err.__class__.__name__}: "
                        f"{_refusal_detail(err)})") from None
    if not isinstance(data, Mapping):
        raise UserError(f"{path} holds a {type(data).__name__}, not a state_dict (a mapping of parameter names to "
                        "tensors): give PopSAN's actor checkpoint")
    bad = [repr(k) for k, v in data.items() if not (isinstance(k, str) and isinstance(v, Tensor))]
    if bad:
        raise UserError(f"{path} is not a plain state_dict: the entries {', '.join(bad)} are not tensors; give "
                        "PopSAN's actor checkpoint")
    return dict(data)


def read_mean_var(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """PopSAN's observation statistics: the pickled list ``[mean, var]``, each ``[N]``, returned as
    float64 arrays. Unpickled with :class:`NumpyOnlyUnpickler`, so no code in the file runs.

    Raises:
        UserError: the file is missing, is not a pickle, names a global other than numpy's array
            machinery, or does not hold two equal-length 1-D float arrays of finite values (var >= 0).
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} does not exist: give PopSAN's observation statistics (e.g. model0_e100_mean_var.p)")
    try:
        with open(path, "rb") as f:
            data = NumpyOnlyUnpickler(f).load()
    except Exception as err:  # noqa: BLE001 - arbitrary bytes fail in many ways (EOFError, TypeError, ...)
        raise UserError(f"{path} is not a pickle of PopSAN's [mean, var] numpy arrays "
                        f"({err.__class__.__name__}: {err})") from None
    if not isinstance(data, (list, tuple)) or len(data) != 2 or not all(isinstance(a, np.ndarray) for a in data):
        raise UserError(f"{path} does not hold PopSAN's [mean, var] (a list of two numpy arrays)")
    mean, var = data
    for name, a in (("mean", mean), ("var", var)):
        if a.dtype.kind != "f" or a.ndim != 1:
            raise UserError(f"{path}: {name} must be a 1-D float array, got dtype {a.dtype} and shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise UserError(f"{path}: {name} holds non-finite values")
    if mean.shape != var.shape:
        raise UserError(f"{path}: mean has shape {mean.shape} but var has {var.shape}")
    if np.any(var < 0):
        raise UserError(f"{path}: var holds negative values")
    return mean.astype(np.float64), var.astype(np.float64)


def _shape_error(path: Path, key: str, got: tuple[int, ...], expected: str) -> UserError:
    return UserError(f"{path}: {key} has shape {got}, expected {expected}; is this a PopSAN actor checkpoint?")


def popsan_sizes(state_dict: Mapping[str, Tensor], path: Path) -> PopSANSizes:
    """Infer and cross-check the sizes of a PopSAN actor ``state_dict`` (keys and shapes in the
    module docstring); ``path`` only names the file in errors.

    Raises:
        UserError: a key is missing or unexpected, or the shapes do not chain into one network.
    """
    hidden = sorted({int(m.group(1)) for k in state_dict if (m := _HIDDEN_KEY.fullmatch(k))})
    if not hidden:
        raise UserError(f"{path} has no snn.hidden_layers.*: is it a PopSAN actor checkpoint?")
    n_hidden = hidden[-1] + 1
    expected = set(_FIXED_KEYS) | {f"snn.hidden_layers.{i}.{p}" for i in range(n_hidden) for p in ("weight", "bias")}
    missing, unexpected = sorted(expected - set(state_dict)), sorted(set(state_dict) - expected)
    if missing or unexpected:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unexpected {', '.join(unexpected)}"] if unexpected else [])
        raise UserError(f"{path} is not a PopSAN actor state_dict: {'; '.join(parts)}")
    shape = {k: tuple(v.shape) for k, v in state_dict.items()}
    for k, v in state_dict.items():
        if not v.is_floating_point():
            raise UserError(f"{path}: {k} has dtype {v.dtype}, expected a float tensor")
        if not bool(torch.isfinite(v).all()):
            raise UserError(f"{path}: {k} holds non-finite values")

    enc = shape["encoder.mean"]
    if len(enc) != 3 or enc[0] != 1:
        raise _shape_error(path, "encoder.mean", enc, "(1, N, J)")
    if shape["encoder.std"] != enc:
        raise _shape_error(path, "encoder.std", shape["encoder.std"], f"{enc} like encoder.mean")
    obs_dim, pop_size = enc[1], enc[2]

    sizes: list[int] = []
    fan_in = obs_dim * pop_size
    for i in range(n_hidden):
        w, b = shape[f"snn.hidden_layers.{i}.weight"], shape[f"snn.hidden_layers.{i}.bias"]
        if len(w) != 2 or w[1] != fan_in:
            raise _shape_error(path, f"snn.hidden_layers.{i}.weight", w, f"(H, {fan_in})")
        if b != (w[0],):
            raise _shape_error(path, f"snn.hidden_layers.{i}.bias", b, f"({w[0]},)")
        sizes.append(w[0])
        fan_in = w[0]

    dw, db = shape["decoder.decoder.weight"], shape["decoder.decoder.bias"]
    if len(dw) != 3 or dw[1] != 1:
        raise _shape_error(path, "decoder.decoder.weight", dw, "(M, 1, J_out)")
    act_dim, out_pop_size = dw[0], dw[2]
    if db != (act_dim,):
        raise _shape_error(path, "decoder.decoder.bias", db, f"({act_dim},)")
    ow, ob = shape["snn.out_pop_layer.weight"], shape["snn.out_pop_layer.bias"]
    if ow != (act_dim * out_pop_size, fan_in):
        raise _shape_error(path, "snn.out_pop_layer.weight", ow, f"({act_dim * out_pop_size}, {fan_in})")
    if ob != (act_dim * out_pop_size,):
        raise _shape_error(path, "snn.out_pop_layer.bias", ob, f"({act_dim * out_pop_size},)")
    return PopSANSizes(obs_dim, pop_size, tuple(sizes), act_dim, out_pop_size)


def build_actor(state_dict: Mapping[str, Tensor], sizes: PopSANSizes, coding: str = "pop-det") -> Actor:
    """The one-seed ``lif-san`` actor (PopSAN's options, its encoder ``coding`` of
    :data:`POPSAN_CODINGS`) holding ``state_dict``'s weights.

    Linear weights ``(out, in)`` become ``[1, in, out]``, biases ``(out,)`` ``[1, 1, out]``; the
    grouped decoder's ``(M, 1, J_out)`` becomes ``[1, M, J_out]`` and its bias ``[1, 1, M]``.
    """
    actor = make_actor("lif-san", sizes.obs_dim, sizes.act_dim, 1.0, (0,), pop_size=sizes.pop_size,
                       out_pop_size=sizes.out_pop_size, hidden_sizes=list(sizes.hidden_sizes),
                       **{**POPSAN_OPTIONS, "coding": coding})
    sd = {k: v.detach().to(torch.float32) for k, v in state_dict.items()}
    linears = [f"snn.hidden_layers.{i}" for i in range(len(sizes.hidden_sizes))] + ["snn.out_pop_layer"]
    ours = {"encoder.mu": sd["encoder.mean"], "encoder.sigma": sd["encoder.std"],
            "decoder.weight": sd["decoder.decoder.weight"].reshape(1, sizes.act_dim, sizes.out_pop_size),
            "decoder.bias": sd["decoder.decoder.bias"].reshape(1, 1, sizes.act_dim)}
    for i, name in enumerate(linears):
        ours[f"layers.{i}.weight"] = sd[f"{name}.weight"].t().unsqueeze(0)
        ours[f"layers.{i}.bias"] = sd[f"{name}.bias"].reshape(1, 1, -1)
    actor.load_state_dict(ours)
    return actor.eval()


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def import_popsan(model_path: str | Path, mean_var_path: str | Path, env_id: str, out_dir: str | Path,
                  force: bool = False, coding: str = "pop-det") -> Path:
    """Write a run folder holding PopSAN's actor as seed 0's policy, with the encoder ``coding`` it
    was trained with (:data:`POPSAN_CODINGS`); returns ``out_dir``.

    The folder has ``config.json`` (env, actor ``lif-san``, actor_options, seeds [0], sizes,
    action bounds, a ``source`` entry naming the imported files and their SHA-256),
    ``policies/seed_0.pt`` (normalisation ``clip((o - mean) / sqrt(var + eps), -3, 3)`` with
    ``eps`` the float32 machine epsilon; actions ``tanh`` in [-1, 1] mapped affinely onto the
    task's bounds, which is PopSAN's ``act_limit * tanh`` for bounds ``[-act_limit, act_limit]``) and
    ``log.txt``.

    Raises:
        UserError: ``out_dir`` exists and is not empty and ``force`` is not set; a file is missing,
            unsafe or not PopSAN's; the checkpoint's observation or action size differs from the
            statistics' or the task's. Nothing is written or deleted then.
    """
    model_path, mean_var_path, out_dir = Path(model_path), Path(mean_var_path), Path(out_dir)
    if coding not in POPSAN_CODINGS:
        raise UserError(f"PopSAN's encoders are --coding {' or '.join(POPSAN_CODINGS)}, not {coding!r}")
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"{out_dir} is a file: give a folder to write the imported run into")
    if out_dir.exists() and any(out_dir.iterdir()) and not force:
        raise UserError(f"{out_dir} already exists and is not empty: choose another --out, or pass --force to "
                        "replace it")
    state_dict = read_checkpoint(model_path)
    sizes = popsan_sizes(state_dict, model_path)
    mean, var = read_mean_var(mean_var_path)
    if mean.shape[0] != sizes.obs_dim:
        raise UserError(f"{mean_var_path} holds statistics of {mean.shape[0]}-dimensional observations, but the "
                        f"checkpoint {model_path} takes {sizes.obs_dim}: give the statistics saved with this model")
    env = make_env(env_id)
    try:
        spec = task_spec(env, env_id)
    finally:
        env.close()
    mismatches = []
    if spec.obs_dim != sizes.obs_dim:
        mismatches.append(f"observations of size {sizes.obs_dim}, but {env_id}'s have size {spec.obs_dim}")
    if spec.act_dim != sizes.act_dim:
        mismatches.append(f"actions of size {sizes.act_dim}, but {env_id}'s have size {spec.act_dim}")
    if mismatches:
        raise UserError(f"the checkpoint {model_path} does not fit {env_id}: it has {'; and '.join(mismatches)}. "
                        "Give the task it was trained on with --env")
    actor = build_actor(state_dict, sizes, coding)

    if out_dir.exists() and force:
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_policy(policy_path(out_dir, 0), actor, mean, var, spec.act_low, spec.act_high, env_id, POPSAN_CLIP, NORM_EPS)
    write_json(out_dir / "config.json", {
        "env": env_id, "actor": "lif-san", "actor_options": actor.options, "seeds": [0],
        "obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "act_low": spec.act_low.tolist(),
        "act_high": spec.act_high.tolist(), "max_episode_steps": spec.max_episode_steps,
        "normalization": {"clip": POPSAN_CLIP, "eps": NORM_EPS},
        "source": {"kind": "popsan", "model": str(model_path.resolve()), "mean_var": str(mean_var_path.resolve()),
                   "model_sha256": _sha256(model_path), "mean_var_sha256": _sha256(mean_var_path)},
        "versions": versions()})
    with open(out_dir / "log.txt", "a") as f:
        f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} imported PopSAN actor {model_path} with statistics "
                f"{mean_var_path} for {env_id}\n")
    return out_dir


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import-popsan", help="turn a PopSAN checkpoint into a run folder",
        description="Import a published PopSAN actor (its state_dict MODEL.pt and its pickled observation "
        "statistics MEAN_VAR.p) as seed 0 of a lif-san run folder, which `mdcsan eval` and mdcsan.load_policy "
        "accept like any run. The files are loaded without running code from them.")
    p.add_argument("model", type=Path, metavar="MODEL.pt", help="PopSAN actor state_dict")
    p.add_argument("mean_var", type=Path, metavar="MEAN_VAR.p", help="PopSAN's pickled [mean, var]")
    p.add_argument("--env", required=True, help="Gymnasium task the actor acts in, e.g. HalfCheetah-v5")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="run folder to write")
    p.add_argument("--force", action="store_true", help="replace an existing, non-empty DIR")
    p.add_argument("--coding", choices=POPSAN_CODINGS, default="pop-det",
                   help="the encoder the actor was trained with: pop-det (deterministic; PopSAN's script on "
                   "HalfCheetah, Ant and task names it does not know) or pop-poi (Poisson; its script on Hopper-v3 "
                   "and Walker2d-v3) (default pop-det)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = import_popsan(args.model, args.mean_var, args.env, args.out, args.force, args.coding)
    print(f"imported {args.model} into {out}; evaluate it with: mdcsan eval {out}")
    return 0
