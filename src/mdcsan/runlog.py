"""The logs of a run folder: evaluations.csv, firing_rates.csv, progress.csv, log.txt, for
learnable dynamic neurons thetas.csv, and, when asked for, TensorBoard events.

Rows of the CSV logs written after the last checkpoint are dropped on resume and written again
(:meth:`RunLogs.truncate_after`); the progress log's partial sums since its last row are part of
the checkpoint (:meth:`RunLogs.state_dict`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import spell
from .errors import UserError
from .neurons import THETA_PARAMETERS
from .runs import EVAL_FIELDS, PROGRESS_FIELDS, RATE_FIELDS, THETA_FIELDS, CsvLog

#: The per-seed metrics of a progress.csv row besides seed, step and steps/s, averaged over the row's steps.
LOGGED_METRICS = ("critic_loss", "actor_loss", "q_mean", "fr_output", "act_saturated", "obs_clipped")


def theta_rows(step: int, seeds: Sequence[int], thetas: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """The rows of ``thetas.csv`` (:data:`~mdcsan.runs.THETA_FIELDS`) for one step: per seed, layer
    and parameter, the number of neurons, the mean and the quartiles (linear interpolation) over
    the layer's neurons. ``thetas``: ``{layer: [E, 4, N]}``, member k being seed ``seeds[k]``."""
    rows = []
    for layer, values in thetas.items():
        x = np.asarray(values, dtype=np.float64)
        q1, median, q3 = np.percentile(x, (25, 50, 75), axis=-1)  # each [E, 4]
        mean = x.mean(axis=-1)
        rows += [{"seed": s, "step": step, "layer": layer, "parameter": name, "n": x.shape[-1],
                  "mean": float(mean[k, i]), "q1": float(q1[k, i]), "median": float(median[k, i]),
                  "q3": float(q3[k, i])}
                 for k, s in enumerate(seeds) for i, name in enumerate(THETA_PARAMETERS)]
    return rows


class RunLogs:
    """The logs of the run in ``run_dir`` for ``seeds``; :meth:`open` creates the files."""

    def __init__(self, run_dir: Path, seeds: list[int], tensorboard: bool, metrics: Sequence[str] = ()) -> None:
        self.run_dir, self.seeds, self.tensorboard = Path(run_dir), list(seeds), tensorboard
        #: the per-seed metrics of a progress row: :data:`LOGGED_METRICS`, then ``metrics``, the
        #: algorithm's own (:attr:`~mdcsan.algorithms.Algorithm.metrics`)
        self.metrics = (*LOGGED_METRICS, *metrics)
        self.evaluations = CsvLog(self.run_dir / "evaluations.csv", EVAL_FIELDS)
        self.rates = CsvLog(self.run_dir / "firing_rates.csv", RATE_FIELDS)
        self.progress = CsvLog(self.run_dir / "progress.csv", (*PROGRESS_FIELDS, *metrics))
        # created at its first write: only runs of learnable dynamic neurons have one
        self.thetas = CsvLog(self.run_dir / "thetas.csv", THETA_FIELDS)
        self.writer: Any = None
        # partial sums of the progress log since its last row: per-seed metrics [E] and counts
        self.sums: dict[str, torch.Tensor] = {}
        self.counts: dict[str, int] = {}

    def open(self) -> None:
        """Create the run folder and the CSV logs where missing, and TensorBoard's writer when asked for."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        for log in (self.evaluations, self.rates, self.progress):
            log.create()
        if self.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise UserError(f"{spell('tensorboard')} needs the tensorboard package: "
                                "pip install -e '.[tensorboard]' in the mdcsan checkout") from None
            self.writer = SummaryWriter(str(self.run_dir / "tensorboard"))

    def line(self, step: int, message: str) -> None:
        """Append a line to ``log.txt``."""
        with open(self.run_dir / "log.txt", "a") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} step {step}: {message}\n")

    def accumulate(self, metrics: dict[str, torch.Tensor]) -> None:
        """Add per-seed metrics ``[E]`` to the sums of the next progress row."""
        for k, v in metrics.items():
            self.sums[k] = self.sums.get(k, 0) + v
            self.counts[k] = self.counts.get(k, 0) + 1

    def write_progress(self, step: int, sps: float) -> None:
        """Write the progress rows of the steps up to ``step`` since the last row (``sps``: their
        steps per second), and start new sums."""
        vals = {k: (v / max(self.counts[k], 1)).cpu().numpy() for k, v in self.sums.items()}
        rows = []
        for k, s in enumerate(self.seeds):
            row: dict[str, Any] = {"seed": s, "step": step, "steps_per_s": round(sps, 2)}
            for name in self.metrics:
                row[name] = float(vals[name][k]) if name in vals and self.counts[name] else ""
            rows.append(row)
            if self.writer is not None:
                for name in self.metrics:
                    if row[name] != "":
                        self.writer.add_scalar(f"seed{s}/{name}", row[name], step)
        self.progress.write(rows)
        self.sums, self.counts = {}, {}

    def write_evaluation(self, step: int, wall_s: float, result: dict[str, Any]) -> None:
        """Write an evaluation at ``step``: per-seed ``return_mean``, ``return_std``,
        ``length_mean`` ``[E]`` and per-layer firing rates ``rates {layer: [E]}``."""
        wall = round(wall_s, 3)
        self.evaluations.write({"seed": s, "step": step, "return_mean": float(result["return_mean"][k]),
                                "return_std": float(result["return_std"][k]),
                                "length_mean": float(result["length_mean"][k]), "wall_s": wall}
                               for k, s in enumerate(self.seeds))
        self.rates.write({"seed": s, "step": step, "layer": layer, "rate": float(r[k])}
                         for layer, r in result["rates"].items() for k, s in enumerate(self.seeds))
        if self.writer is not None:
            for k, s in enumerate(self.seeds):
                self.writer.add_scalar(f"seed{s}/eval_return", result["return_mean"][k], step)
                for layer, r in result["rates"].items():
                    self.writer.add_scalar(f"seed{s}/firing_rate_{layer}", r[k], step)

    def write_thetas(self, step: int, thetas: Mapping[str, torch.Tensor]) -> None:
        """Write the distribution of the learnable dynamic-neuron parameters at ``step``
        (:func:`theta_rows`); ``thetas``: ``{layer: theta_param [E, 4, N]}``. Reads them only."""
        self.thetas.create()
        self.thetas.write(theta_rows(step, self.seeds, {k: v.detach().cpu().numpy() for k, v in thetas.items()}))

    def state_dict(self) -> dict[str, Any]:
        """The progress log's partial sums, for a checkpoint."""
        return {"progress_acc": {k: v.cpu() for k, v in self.sums.items()}, "progress_n": dict(self.counts)}

    def load_state_dict(self, state: dict[str, Any], device: torch.device) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.sums = {k: v.to(device) for k, v in state["progress_acc"].items()}
        self.counts = dict(state["progress_n"])

    def truncate_after(self, step: int) -> None:
        """Drop the CSV rows written after ``step`` (the last checkpoint's): they are written again."""
        for log in (self.evaluations, self.rates, self.progress, self.thetas):
            log.truncate_after(step)

    def close(self) -> None:
        """Close TensorBoard's writer."""
        if self.writer is not None:
            self.writer.close()

