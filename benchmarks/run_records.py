"""What the run folders' ``config.json`` records say about how they trained, as the Markdown tables
the results READMEs hold (``tests/test_results.py`` checks them against the records):

    python benchmarks/run_records.py cells results/paper-main-300k/*-v5_*
    python benchmarks/run_records.py mujoco results/paper-main-300k/report/improvement.csv

``cells``: one row per run folder, in the order given: its seeds, precision, worker processes (the
seeds of each), resumptions (``resume_commands``) and MuJoCo and PyTorch versions. ``mujoco``: for
each pair of configurations that ``mdcsan report`` compares (its ``improvement.csv``), the MuJoCo
versions of the two sides on each task.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def seed_list(seeds: list[int]) -> str:
    """``[0, 1, 2]`` as ``0-2``, ``[3]`` as ``3``, any other list with commas."""
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def cells_table(run_dirs: list[Path]) -> str:
    """The table of ``run_dirs``, one row each."""
    lines = ["| run folder | seeds | precision | processes (their seeds) | resumed | MuJoCo | PyTorch |",
             "| --- | --- | --- | --- | ---: | --- | --- |"]
    for run_dir in run_dirs:
        record = json.loads((run_dir / "config.json").read_text())
        blocks = record.get("worker_seeds") or [record["seeds"]]
        resumes = len(record.get("resume_commands") or [])
        versions = record.get("versions", {})
        lines.append(f"| `{run_dir.name}` | {seed_list(record['seeds'])} | {record.get('precision') or '–'} "
                     f"| {len(blocks)} ({' + '.join(seed_list(b) for b in blocks)}) | {resumes or '–'} "
                     f"| {versions.get('mujoco', '–')} | {versions.get('torch', '–')} |")
    return "\n".join(lines)


def mujoco_table(improvement_csv: Path) -> str:
    """Per compared pair (``higher`` / ``lower``, in the file's order), per task, ``HIGHER; LOWER``
    MuJoCo versions, in bold where they differ; ``–`` where the pair is not compared."""
    with Path(improvement_csv).open(newline="") as f:
        rows = list(csv.DictReader(f))
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    pairs = list(dict.fromkeys((r["higher"], r["lower"]) for r in rows))
    cell = {(r["higher"], r["lower"], r["task"]): (r["higher_mujoco"], r["lower_mujoco"]) for r in rows}
    lines = ["| higher / lower | " + " | ".join(tasks) + " |", "| --- | " + " | ".join("---" for _ in tasks) + " |"]
    for higher, lower in pairs:
        cells = []
        for task in tasks:
            versions = cell.get((higher, lower, task))
            text = "–" if versions is None else f"{versions[0]}; {versions[1]}"
            cells.append(f"**{text}**" if versions is not None and versions[0] != versions[1] else text)
        lines.append(f"| {higher} / {lower} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="table", required=True)
    sub.add_parser("cells", help="one row per run folder").add_argument("runs", nargs="+", type=Path)
    sub.add_parser("mujoco", help="MuJoCo versions of compared pairs").add_argument("improvement", type=Path)
    args = p.parse_args()
    print(cells_table(args.runs) if args.table == "cells" else mujoco_table(args.improvement))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
