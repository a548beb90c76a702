"""The ``mdcsan experiment`` command: its parser (:func:`add_parser`) and what it does
(:func:`run`): expand, scale and split a grid, then print what each job needs (``--dry-run``) or run
the jobs with the runner ``--backend`` names."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from .grid import expand_grid, load_grid, scale, select_tasks, shipped_grids, split_seeds
from .jobs import Runner, plan
from .local import LocalRunner
from .ray_runner import RayRunner
from .state import RUNNABLE, run_state


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register the ``experiment`` subcommand."""
    shipped = []
    for name in shipped_grids():
        shipped.append(f"{name}: {load_grid(name).get('description', '')}")
    p = sub.add_parser(
        "experiment", help="run a grid of training configurations (the paper's experiments)",
        description="Run every configuration of a grid (tasks x actors x algos x codings x neurons), each as one "
        "`mdcsan train` process training all seeds into RUNS_DIR/NAME, e.g. runs/Hopper-v5_mdc-san_pop_dn. Run "
        "again, it skips finished runs, resumes unfinished ones and starts missing ones; a failing configuration "
        "does not stop the others. Ends with a summary; the exit status is 1 when a configuration failed.",
        epilog="Shipped grids (the paper's protocol: seeds 0-9, 1M steps, evaluation every 10k steps over 10 "
        "episodes, 10k random start steps): " + "; ".join(shipped) + ". A grid file is TOML: tasks = [...], "
        "actors = [...], optional algos = [...] (td3, ddpg, sac; default td3), codings = [...] and neurons = [...] "
        "(spiking actors only) and pop_outputs = [...] (pop-dan only), a [train] table of other `mdcsan train` "
        "settings (seeds, total_steps, eval_every, ...), and per task an optional [env_kwargs.\"TASK\"] table of its "
        "keyword arguments of gymnasium.make (--env-kwargs; its run folders are named NAME_kw-ID).")
    p.add_argument("grid", metavar="GRID", help=f"grid TOML file, or a shipped grid: {', '.join(shipped_grids())}")
    p.add_argument("--total-steps", type=int, metavar="N",
                   help="steps per seed instead of the grid's, more than its random start steps (10000 in the "
                   "shipped grids); evaluation every min(eval_every, N) steps")
    p.add_argument("--envs", nargs="+", metavar="TASK",
                   help="only the configurations of these of the grid's tasks (default: all), e.g. --envs Hopper-v5")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S", help="seeds instead of the grid's")
    p.add_argument("--seeds-per-run", type=int, metavar="K",
                   help="train each configuration's seeds as runs of at most K seeds (folders NAME_seedsA-B, "
                   "NAME_seedA for one: runs of other seeds never share a folder), one process each; smaller "
                   "processes train faster per seed on a CPU, and with --backend ray they run side by side (on 2 "
                   "cores: K = 5 for 10 seeds). mdcsan report pools the seeds again (default: all seeds in one run)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), metavar="DIR",
                   help="folder of the run folders (default: runs)")
    p.add_argument("--dry-run", action="store_true",
                   help="print what each configuration needs and its `mdcsan train` command; run nothing")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: one configuration after another on this machine (default); ray: every configuration "
                   "as a task of a Ray cluster, concurrently (the ray extra: pip install -e '.[ray]' in the "
                   "checkout; the runs folder must be on storage every node sees)")
    p.add_argument("--address", metavar="ADDRESS",
                   help="with --backend ray: the Ray cluster to connect to, HOST:PORT of its head, or auto for the "
                   "one `ray start` started on this machine (default: RAY_ADDRESS, else a new local Ray instance)")
    p.add_argument("--cpus-per-task", type=int, default=1, metavar="N",
                   help="with --backend ray: CPUs each configuration asks for (default 1); cuda ones also get a GPU")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``mdcsan experiment`` from parsed arguments; returns the exit status. Every flag and
    configuration is checked before a job starts or Ray is imported."""
    runner: Runner = RayRunner(args.address, args.cpus_per_task) if args.backend == "ray" else LocalRunner()
    grid = load_grid(args.grid)
    configurations = scale(select_tasks(expand_grid(grid), args.envs), args.total_steps, args.seeds)
    jobs = plan(split_seeds(configurations, args.seeds_per_run), args.runs_dir)
    runs = f" as {len(jobs)} runs" if len(jobs) != len(configurations) else ""
    print(f"experiment {grid['name']}: {len(configurations)} configurations{runs} in {args.runs_dir}")
    if args.dry_run:
        for i, job in enumerate(jobs, 1):
            state = run_state(job.run_dir, job.configuration.train)
            print(f"[{i}/{len(jobs)}] {job.name}: {state.detail}")
            if state.action in RUNNABLE:
                print("    " + shlex.join(["mdcsan", "train", *job.train_args(state.action)]))
        return 0
    result = runner.run_jobs(jobs)
    print(result.summary())
    return result.exit_status
