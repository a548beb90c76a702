"""What the run folders' ``config.json`` records say about how they trained, as the Markdown tables
the results READMEs hold (``tests/test_results.py`` checks them against the records):

    python benchmarks/run_records.py cells results/paper-main-300k/*-v5_*
    python benchmarks/run_records.py mujoco results/paper-main-300k/report/improvement.csv
    python benchmarks/run_records.py policies results

``cells``: one row per run folder, in the order given: its seeds, precision, worker processes (the
seeds of each), resumptions (``resume_commands``) and MuJoCo and PyTorch versions. ``mujoco``: for
each pair of configurations that ``mdcsan report`` compares (its ``improvement.csv``), the MuJoCo
versions of the two sides on each task. ``policies``: every run folder under a folder that keeps its
policies (``policies/seed_K.pt``), one line per top folder, one-seed folders of a cell as a range.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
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


def with_policies(root: Path) -> str:
    """A Markdown list of the run folders under ``root`` that keep policies: per folder directly
    under ``root``, the paths of those folders inside it; one-seed folders ``NAME_seedA`` to
    ``NAME_seedB`` of consecutive seeds shown as one range, `NAME_seedA` ... `_seedB`."""
    found: dict[str, list[str]] = {}
    for policies in sorted(Path(root).glob("**/policies")):
        if policies.is_dir() and (policies.parent / "config.json").is_file():
            top, *inside = policies.parent.relative_to(root).parts
            found.setdefault(top, []).append("/".join(inside) or ".")
    lines = []
    for top, paths in found.items():
        entries: list[list] = []  # [path] or [NAME_seed, first seed, last seed]
        for path in paths:
            one_seed = re.fullmatch(r"(.*_seed)(\d+)", path)
            last = entries[-1] if entries else []
            if one_seed is None:
                entries.append([path])
            elif len(last) == 3 and last[0] == one_seed[1] and last[2] == int(one_seed[2]) - 1:
                last[2] = int(one_seed[2])
            else:
                entries.append([one_seed[1], int(one_seed[2]), int(one_seed[2])])
        shown = [f"`{e[0]}`" if len(e) == 1 else f"`{e[0]}{e[1]}`" if e[1] == e[2] else
                 f"`{e[0]}{e[1]}` ... `_seed{e[2]}`" for e in entries]
        lines.append(f"- `{top}/`: " + ", ".join(shown))
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="table", required=True)
    sub.add_parser("cells", help="one row per run folder").add_argument("runs", nargs="+", type=Path)
    sub.add_parser("mujoco", help="MuJoCo versions of compared pairs").add_argument("improvement", type=Path)
    sub.add_parser("policies", help="run folders that keep their policies").add_argument("root", type=Path)
    args = p.parse_args()
    if args.table == "cells":
        print(cells_table(args.runs))
    elif args.table == "mujoco":
        print(mujoco_table(args.improvement))
    else:
        print(with_policies(args.root))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
