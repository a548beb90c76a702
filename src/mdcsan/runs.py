"""Run folders: config, metrics, checkpoints and per-seed policy files, and ``load_policy``.

Layout of a run folder::

    config.json          every setting, the task's sizes, package versions, the command that
                         started the run and each one that resumed it, as typed in the runs
                         folder (:func:`typed_command`)
    evaluations.csv      seed,step,return_mean,return_std,length_mean,wall_s
    firing_rates.csv     seed,step,layer,rate   (spiking actors, measured on evaluation episodes)
    thetas.csv           seed,step,layer,parameter,n,mean,q1,median,q3   (learnable dynamic neurons:
                         each theta's distribution over a layer's neurons at each evaluation)
    progress.csv         training losses, mean Q, steps per second, output firing rate
    checkpoint.pt        everything needed to resume exactly, but the replay contents
    replay/chunk_N.pt    the replay contents, saved incrementally: chunk N holds the slots written
                         between checkpoints N-1 and N (see :class:`ReplayChunks`)
    policies/seed_K.pt   one deployable policy per seed (actor, normalisation, action bounds)
    log.txt              what happened, in words

A run of ``--workers W`` (W > 1) keeps in ``workers/0`` ... ``workers/W-1`` one such folder per
block of seeds, each trained by its own process with its own checkpoint; its top folder holds the
config.json of the whole run, its own log.txt, and the CSVs and policies merged from the blocks
(:func:`merge_worker_folders`), so that every command reading a run folder reads it as one run.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import platform
import re
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .actors import Actor, make_actor, recorded_options
from .config import read_record, spell
from .envs import to_bounds
from .errors import UserError
from .replay import ReplayStore

EVAL_FIELDS = ("seed", "step", "return_mean", "return_std", "length_mean", "wall_s")
RATE_FIELDS = ("seed", "step", "layer", "rate")
THETA_FIELDS = ("seed", "step", "layer", "parameter", "n", "mean", "q1", "median", "q3")
PROGRESS_FIELDS = ("seed", "step", "critic_loss", "actor_loss", "q_mean", "steps_per_s", "fr_output", "act_saturated",
                   "obs_clipped")
POLICY_FORMAT = "mdcsan-policy-1"


def versions() -> dict[str, str]:
    """Versions of Python and of the packages a result depends on, and the CPU that computed it
    (``cpu``, its model; ``cpu_capability``, the vector instructions PyTorch's CPU kernels chose):
    float32 kernels round alike only on the same kind of CPU."""
    import gymnasium
    import mujoco

    from . import __version__
    from .machine import cpu_model

    return {"python": platform.python_version(), "mdcsan": __version__, "torch": torch.__version__,
            "numpy": np.__version__, "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__,
            "cpu": cpu_model(), "cpu_capability": torch.backends.cpu.get_cpu_capability()}


def typed_command(argv: Sequence[str], run_dir: Path) -> list[str]:
    """``argv``, a command that made or resumed the run in ``run_dir``, as a user types it in the
    runs folder (the folder holding ``run_dir``), for the run's ``config.json``: no path of the
    machine that trained it. The mdcsan program (its console script, or the module file of
    ``python -m mdcsan.cli``) becomes ``mdcsan`` and another program given by an absolute path its
    file name; an argument (``PATH`` or ``--flag=PATH``, read against the working directory) that
    names the runs folder or something in it that exists, the run folder first of all, becomes
    relative to the runs folder (``.`` for the runs folder itself). Other arguments stay as given."""
    runs = Path(run_dir).resolve().parent

    def relative(token: str) -> str:
        flag, eq, value = token.partition("=") if token.startswith("--") else ("", "", token)
        if not value or (value.startswith("-") and not eq):
            return token
        path = Path(value).resolve()
        if (path != runs and runs not in path.parents) or not path.exists():
            return token
        return flag + eq + os.path.relpath(path, runs)

    if not argv:
        return []
    program = Path(argv[0])
    if program.name == "mdcsan" or program.resolve().parent == Path(__file__).resolve().parent:
        name = "mdcsan"
    else:
        name = program.name if program.is_absolute() else argv[0]
    return [name, *(relative(t) for t in argv[1:])]


def command_record(run_dir: Path, resumed: bool) -> dict[str, list[Any]]:
    """The commands that made a run, for its ``config.json``: ``command``, the one that started it,
    kept through every resume, and ``resume_commands``, each command that resumed it since, this
    process's last. This process's command is ``sys.argv`` as :func:`typed_command` writes it; the
    commands of earlier processes stay as their config.json recorded them. A new run
    (``resumed=False``) has only its own command."""
    mine = typed_command(sys.argv, run_dir)
    if not resumed:
        return {"command": mine, "resume_commands": []}
    try:
        previous = read_record(run_dir)
    except UserError:
        previous = {}
    return {"command": previous.get("command", mine), "resume_commands": [*previous.get("resume_commands", []), mine]}


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, write) -> None:
    """Write a file so that a crash leaves either the old or the new complete file: ``write(f)``
    into a temporary file beside it, flush, fsync, rename over the target, fsync the folder.

    An :class:`OSError` (a full disk: ``errno.ENOSPC``) leaves the old file in place, removes the
    temporary one and is raised with ``filename`` set to ``path`` when the failing call gave none.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except OSError as err:
        if err.filename is None:
            err.filename = str(path)
        raise
    finally:
        if tmp.exists():
            tmp.unlink()


def torch_bytes(obj: Any) -> bytes:
    """``obj`` serialised by ``torch.save``, in memory (so a failing disk raises a plain
    :class:`OSError` from ``write``, not torch's own error from inside its zip writer)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def atomic_torch_save(obj: Any, path: Path) -> None:
    data = torch_bytes(obj)
    atomic_write(path, lambda f: f.write(data))


def write_json(path: Path, data: dict) -> None:
    atomic_write(path, lambda f: f.write(json.dumps(data, indent=2, sort_keys=True).encode()))


class CsvLog:
    """An append-only CSV file with a fixed header and ``\n`` line ends; every write is flushed.
    :meth:`create` writes the header of a missing or empty file."""

    def __init__(self, path: Path, fields: Sequence[str]) -> None:
        self.path, self.fields = Path(path), tuple(fields)

    def create(self) -> None:
        """Write the header, unless the file already holds one."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            with open(self.path, "w", newline="") as f:
                csv.writer(f, lineterminator="\n").writerow(self.fields)

    def write(self, rows: Iterable[dict[str, Any]]) -> None:
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, self.fields, lineterminator="\n")
            for row in rows:
                w.writerow(row)
            f.flush()

    def truncate_after(self, step: int) -> None:
        """Drop rows written after ``step`` (work a crash lost; it is redone on resume), and a last
        row that a crash or a full disk cut short (no line end)."""
        if not self.path.exists():
            return
        text = self.path.read_text()
        if not text.endswith("\n"):
            text = text[:text.rfind("\n") + 1]
        reader = csv.DictReader(io.StringIO(text, newline=""))
        rows = [r for r in reader if int(r["step"]) <= step]
        # the file's own header: progress.csv has the columns of its run's algorithm
        fields = reader.fieldnames or self.fields
        atomic_write(self.path, lambda f: f.write(_csv_text(fields, rows).encode()))


def _csv_text(fields: Sequence[str], rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fields, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def csv_header(path: Path) -> list[str]:
    """The column names of a CSV file (empty for an empty file)."""
    with open(path, newline="") as f:
        return next(csv.reader(f), [])


CHUNK_FORMAT = "mdcsan-replay-chunk-1"
_CHUNK_NAME = re.compile(r"chunk_\d{6,}\.pt(\.tmp)?")


class ReplayChunks:
    """A replay store saved incrementally into a folder (``RUN_DIR/replay``), one append-only
    chunk file per checkpoint, so that a checkpoint writes only what is new, not the whole buffer.

    Chunk N holds the slots the store changed since chunk N-1 (:meth:`ReplayStore.slots_since`).
    A checkpoint records the valid chunks (name, size, SHA-256) with :meth:`state`; replaying
    them in order into an empty store rebuilds the ring exactly, wrap-around included. A chunk
    whose slots later chunks have all overwritten (the ring went round) is dropped from the record
    and its file deleted once the checkpoint that no longer needs it is complete. Files that no
    checkpoint records (a crash between a chunk and its checkpoint) are ignored and removed by
    :meth:`remove_strays`.

    Use: ``saved = chunks.write(store)`` before the checkpoint, store ``saved`` in it, then
    ``chunks.commit(saved)`` once the checkpoint is complete.
    """

    def __init__(self, folder: Path, n_seeds: int) -> None:
        self.folder = Path(folder)
        self.records: list[dict[str, Any]] = []
        self.next_id = 0
        self.saved_written = torch.zeros(n_seeds, dtype=torch.long)

    def write(self, store: ReplayStore) -> dict[str, Any]:
        """Write, atomically, the chunk of the slots changed since the last commit (none when
        nothing changed). Returns what the next checkpoint must hold: ``chunks`` (the records of
        the chunks still needed, oldest first, each ``name``, ``bytes``, ``sha256``, ``written``
        and ``count`` per seed), ``next_id`` and the store's ``head`` and ``written``."""
        chunk = store.slots_since(self.saved_written)
        records, next_id = list(self.records), self.next_id
        if int(chunk["count"].sum()) > 0:
            self.folder.mkdir(parents=True, exist_ok=True)
            name = f"chunk_{next_id:06d}.pt"
            data = torch_bytes({"format": CHUNK_FORMAT, **chunk})
            atomic_write(self.folder / name, lambda f: f.write(data))
            records.append({"name": name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(),
                            "written": chunk["written"].tolist(), "count": chunk["count"].tolist()})
            next_id += 1
        # a chunk is wholly overwritten once every seed with slots in it has written a full ring since
        now = chunk["written"].tolist()
        records = [r for r in records
                   if not all(c == 0 or now[k] - w >= store.capacity
                              for k, (w, c) in enumerate(zip(r["written"], r["count"], strict=True)))]
        return {"chunks": records, "next_id": next_id, **store.cursor()}

    def commit(self, saved: dict[str, Any]) -> None:
        """Make ``saved`` (from :meth:`write`) current once the checkpoint holding it is complete,
        and delete the files of the chunks it no longer needs."""
        keep = {r["name"] for r in saved["chunks"]}
        for r in self.records:
            if r["name"] not in keep:
                (self.folder / r["name"]).unlink(missing_ok=True)
        self.records, self.next_id = list(saved["chunks"]), int(saved["next_id"])
        self.saved_written = saved["written"].clone()

    def restore(self, state: dict[str, Any], store: ReplayStore) -> None:
        """Rebuild ``store`` (empty) from what a checkpoint holds (a :meth:`write` result).

        Raises:
            UserError: a chunk is missing, cut short, altered or from another run.
        """
        for r in state["chunks"]:
            path = self.folder / r["name"]
            if not path.is_file():
                raise UserError(f"{path} is missing: the checkpoint needs it to rebuild the replay buffer, so the "
                                f"run cannot be resumed exactly; start it again with {spell('force', True)}")
            data = path.read_bytes()
            if len(data) != r["bytes"] or hashlib.sha256(data).hexdigest() != r["sha256"]:
                raise UserError(f"{path} is not the chunk the checkpoint recorded (cut short, altered or from another "
                                f"run); the run cannot be resumed exactly: start it again with {spell('force', True)}")
            store.put_slots(torch.load(io.BytesIO(data), map_location="cpu", weights_only=True))
        store.load_cursor(state)
        self.records, self.next_id = list(state["chunks"]), int(state["next_id"])
        self.saved_written = state["written"].clone()

    def remove_strays(self) -> None:
        """Delete chunk files (and temporary files) that the current records do not hold."""
        if not self.folder.is_dir():
            return
        keep = {r["name"] for r in self.records}
        for path in self.folder.iterdir():
            if _CHUNK_NAME.fullmatch(path.name) and path.name not in keep:
                path.unlink()


#: The CSVs of a run folder that a run of several workers merges, each with its blocks' header.
RUN_CSVS = ("evaluations.csv", "progress.csv", "firing_rates.csv", "thetas.csv")


def worker_dirs(run_dir: Path, workers: int) -> list[Path]:
    """The block folders of a run of ``workers`` worker processes (none for one)."""
    return [Path(run_dir) / "workers" / str(k) for k in range(workers)] if workers > 1 else []


def merge_worker_folders(run_dir: Path, blocks: Sequence[Path]) -> None:
    """Write into ``run_dir`` each CSV of :data:`RUN_CSVS` holding the rows of every block folder
    (ordered by step, then by the blocks' order, which keeps the seeds in order), and copy each
    block's policies that changed since the last merge. Every file is replaced atomically, so a
    reader never sees half a merge."""
    run_dir = Path(run_dir)
    for name in RUN_CSVS:
        files = [b / name for b in blocks if (b / name).is_file()]
        if not files:
            continue
        parts, fields = [read_csv(f) for f in files], csv_header(files[0])
        rows = sorted((r for part in parts for r in part), key=lambda r: int(float(r["step"])))
        atomic_write(run_dir / name, lambda f, rows=rows, fields=fields: f.write(_csv_text(fields, rows).encode()))
    for block in blocks:
        for source in sorted((block / "policies").glob("seed_*.pt")):
            target = run_dir / "policies" / source.name
            if target.is_file() and target.stat().st_mtime_ns >= source.stat().st_mtime_ns:
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            data = source.read_bytes()
            atomic_write(target, lambda f, data=data: f.write(data))


def policy_path(run_dir: Path, seed: int) -> Path:
    return Path(run_dir) / "policies" / f"seed_{seed}.pt"


def evaluation_rows(run_dir: Path) -> dict[tuple[int, int], dict[str, str]]:
    """The rows of ``run_dir``'s ``evaluations.csv`` (:data:`EVAL_FIELDS`) by (seed, step), in the
    file's order (empty without the file)."""
    path = Path(run_dir) / "evaluations.csv"
    return {(int(row["seed"]), int(row["step"])): row for row in (read_csv(path) if path.is_file() else [])}


def last_evaluations(run_dir: Path) -> dict[int, dict[str, str]]:
    """Each seed's last row of ``run_dir``'s ``evaluations.csv`` (:data:`EVAL_FIELDS`): the
    evaluation its policy file was written at (empty without the file)."""
    last: dict[int, dict[str, str]] = {}
    for (seed, step), row in evaluation_rows(run_dir).items():
        if seed not in last or step >= int(last[seed]["step"]):
            last[seed] = row
    return last


def last_eval_steps(run_dir: Path) -> dict[int, int]:
    """Each seed's last evaluation step in ``run_dir`` (:func:`last_evaluations`)."""
    return {seed: int(row["step"]) for seed, row in last_evaluations(run_dir).items()}


def save_policy(path: Path, actor: Actor, obs_mean: np.ndarray, obs_var: np.ndarray, act_low: np.ndarray,
                act_high: np.ndarray, env_id: str, clip: float, eps: float, obs_norm: str = "clip",
                step: int | None = None) -> None:
    """Write one seed's deployable policy (``actor`` must have one member); ``obs_norm`` is the
    run's observation normalisation (:data:`~mdcsan.replay.OBS_NORMS`), ``step`` the training step
    of the evaluation it is written at (None where it was not trained here: an imported policy)."""
    if actor.n_seeds != 1:
        raise ValueError("save_policy needs a one-seed actor; use actors.select_member first")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save({
        "format": POLICY_FORMAT, "env": env_id, "seed": actor.seeds[0], "actor_config": actor.config,
        "state_dict": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        "obs_mean": torch.as_tensor(obs_mean, dtype=torch.float64),
        "obs_var": torch.as_tensor(obs_var, dtype=torch.float64),
        "act_low": torch.as_tensor(act_low, dtype=torch.float64),
        "act_high": torch.as_tensor(act_high, dtype=torch.float64),
        "clip": float(clip), "eps": float(eps), "obs_norm": obs_norm, "step": step}, path)


class Policy:
    """A trained actor ready to act on raw observations.

    ``act(obs)``: ``obs`` ``[obs_dim]`` or ``[B, obs_dim]`` -> actions ``[act_dim]`` or
    ``[B, act_dim]`` within the task's bounds. Observation normalisation (``obs_norm``, as in
    training: ``clip``, ``running`` or ``none``) is applied inside. A spiking actor with random
    input spikes (``pop-poi``, ``pop-uni``, ``poi``) draws them from the policy's own generator,
    seeded with its ``seed``: a freshly loaded policy acts the same on the same observations.
    ``obs_mean`` and ``obs_var`` are the run's observation statistics as it kept them (float64),
    from which ``mdcsan eval`` normalises exactly as training did. ``step`` is the training step
    of the evaluation the policy was written at: its row of ``evaluations.csv`` (None for an
    imported policy, and for policy files written before it was recorded).
    """

    def __init__(self, actor: Actor, obs_mean: np.ndarray, obs_var: np.ndarray, act_low: np.ndarray,
                 act_high: np.ndarray, env_id: str, seed: int, clip: float, eps: float,
                 obs_norm: str = "clip", step: int | None = None) -> None:
        self.actor = actor.eval()
        self.env_id, self.seed, self.step = env_id, seed, step
        self.obs_dim, self.act_dim = actor.obs_dim, actor.act_dim
        #: the observation statistics as the run kept them, ``[obs_dim]`` float64
        self.obs_mean, self.obs_var = np.asarray(obs_mean, dtype=np.float64), np.asarray(obs_var, dtype=np.float64)
        self.eps = eps
        self.mean = np.asarray(obs_mean, dtype=np.float32)
        self.inv_std = (1.0 / np.sqrt(np.asarray(obs_var, dtype=np.float64) + eps)).astype(np.float32)
        self.act_low, self.act_high = np.asarray(act_low), np.asarray(act_high)
        self.clip, self.obs_norm = clip, obs_norm
        self.generator = torch.Generator().manual_seed(seed)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """What the actor sees of raw observations ``[B, obs_dim]`` (float32)."""
        if self.obs_norm == "none":
            return obs.astype(np.float32)
        z = (obs.astype(np.float32) - self.mean) * self.inv_std
        return np.clip(z, -self.clip, self.clip) if self.obs_norm == "clip" else z

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.obs_dim:
            raise ValueError(f"expected an observation of shape [{self.obs_dim}] or [B, {self.obs_dim}], "
                             f"got {list(obs.shape)}")
        with torch.no_grad():
            x = torch.from_numpy(self.normalize(batch)).unsqueeze(0)
            a = self.actor.forward_with_stats(x, self.generator)[0][0].numpy()
        a = to_bounds(a.astype(np.float64) / self.actor.act_limit, self.act_low, self.act_high)
        return a[0] if single else a


def _load_policy_file(path: Path) -> Policy:
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise UserError(f"{path} is not a readable mdcsan policy file ({err.__class__.__name__}: {err})") from None
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        raise UserError(f"{path} is not an mdcsan policy file (format {POLICY_FORMAT} expected)")
    cfg = data["actor_config"]
    actor = make_actor(cfg["name"], cfg["obs_dim"], cfg["act_dim"], cfg["act_limit"], (data["seed"],),
                       **recorded_options(cfg["name"], cfg["options"]))
    actor.load_state_dict(data["state_dict"])
    return Policy(actor, data["obs_mean"].numpy(), data["obs_var"].numpy(), data["act_low"].numpy(),
                  data["act_high"].numpy(), data["env"], int(data["seed"]), data["clip"], data["eps"],
                  data.get("obs_norm", "clip"), data.get("step"))


def policy_seeds(run_dir: Path) -> list[int]:
    folder = Path(run_dir) / "policies"
    return sorted(int(p.stem.split("_", 1)[1]) for p in folder.glob("seed_*.pt")) if folder.is_dir() else []


def load_policy(path: str | os.PathLike, seed: int | None = None) -> Policy:
    """Load a policy from a run folder (``seed``: which seed's policy; default the lowest) or from a
    policy file.

    Raises:
        UserError: ``path`` does not exist, or holds no policy (for ``seed``).
    """
    path = Path(path)
    if path.is_file():
        return _load_policy_file(path)
    if not path.is_dir():
        raise UserError(f"{path} does not exist: give a run folder or a policy file")
    seeds = policy_seeds(path)
    if not seeds:
        raise UserError(f"{path} holds no policies (policies/seed_K.pt); has the run reached its first evaluation?")
    if seed is None:
        seed = seeds[0]
    if seed not in seeds:
        raise UserError(f"{path} has no policy for seed {seed}; seeds with policies: {seeds}")
    return _load_policy_file(policy_path(path, seed))
