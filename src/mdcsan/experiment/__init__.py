"""``mdcsan experiment``: run a grid of configurations, each one multi-seed training run.

A grid is a TOML file (the shipped ones are in ``mdcsan/grids``)::

    description = "what the grid reproduces"   # optional
    tasks = ["Hopper-v5", "Ant-v5"]             # Gymnasium task ids
    actors = ["dan", "mdc-san"]                 # `mdcsan train --actor` names
    algos = ["td3", "sac"]                      # optional, `--algo` names (default: td3)
    codings = ["pop", "poi"]                    # optional, spiking actors only (default: the actor's)
    neurons = ["dn", "lif"]                     # optional, spiking actors only (default: the actor's);
                                                # a kind of your own as "MODULE:ATTR"
    pop_outputs = ["relu", "linear"]            # optional, pop-dan only (default: the actor's)

    [train]                                     # optional: any other `mdcsan train` setting
    seeds = [0, 1, 2]                           # (flag name with '_' for '-'), shared by all
    total_steps = 1_000_000

    [env_kwargs."Ant-v5"]                       # optional, per task: `--env-kwargs`, keyword
    ctrl_cost_weight = 0.25                     # arguments of gymnasium.make for its cells

The configurations are the product tasks x actors x algos x codings x neurons, in that order;
codings, neurons and the spiking-only settings (:data:`~mdcsan.config.SPIKING_SETTINGS`) do not
apply to, nor multiply, the non-spiking actors (``dan``, ``pop-dan``), ``pop_outputs``
(``--pop-output``) multiplies ``pop-dan`` only, and a setting of some algorithms only
(:data:`~mdcsan.config.ALGORITHM_SETTINGS`, e.g. TD3's ``policy_delay``, SAC's ``log_std``) is
dropped for the others. Each configuration is one ``mdcsan train`` process training all
seeds, in its own run folder ``RUNS_DIR/NAME``, NAME being ``TASK_ACTOR``,
``TASK_ACTOR_CODING_NEURON`` (e.g. ``Hopper-v5_mdc-san_pop_dn``) or ``TASK_pop-dan_OUTPUT``, with
``_ALGO`` after it for an algorithm other than TD3 (``Hopper-v5_dan_sac``,
``Hopper-v5_mdc-san_pop_dn_sac``; ``_sac-popsan`` with ``log_std = "popsan"``); a
spiking configuration whose ``[train]`` sets ``dn_theta`` (pre-learned neuron parameters in place
of theta*) adds ``_theta-ID``, ID naming the file's four values, not its path
(:func:`~mdcsan.experiment.grid.theta_id`; e.g. ``Hopper-v5_mdc-san_pop_dn_theta-1a2b3c4d``), so
that it never shares theta*'s folder; likewise a task with ``env_kwargs`` adds ``_kw-ID`` to the
names of its configurations, ID naming the arguments
(:func:`~mdcsan.experiment.grid.env_kwargs_id`; e.g. ``Walker2d-v5_dan_kw-1a2b3c4d``). A task's
keyword arguments are checked when the grid is read, by making the task once. A
neuron named ``MODULE:ATTR`` (a :class:`~mdcsan.neurons.NeuronKind` of the user's,
:func:`~mdcsan.neurons.neuron_kind`) is imported by each training process from the Python path it
inherits, and named in the folder with ``-`` for ``:``. Grids that share a configuration with the
same settings share its run folder.

Running a grid again does only what is missing: a run whose checkpoint has reached its total steps
is skipped, an unfinished one is resumed from its checkpoint (``total_steps`` may have grown), a
missing one is started. A folder holding a run with other settings is reported, never overwritten.

What to run is kept apart from how, one module each, every one importing only those listed before
it:

- :mod:`~mdcsan.experiment.grid`: :func:`load_grid`, :func:`expand_grid`, :func:`select_tasks`,
  :func:`scale` and :func:`split_seeds` give :class:`Configuration` s;
  :func:`mdcsan.config.train_flags` their ``mdcsan train`` flags.
- :mod:`~mdcsan.experiment.state`: :func:`run_state` says what a run folder needs
  (:class:`RunState`).
- :mod:`~mdcsan.experiment.process`: the lock a configuration trains under
  (:func:`claim_lock`, :func:`lock_owner`), relaying a training process's output (:func:`relay`), why it failed
  (:func:`exit_reason`).
- :mod:`~mdcsan.experiment.jobs`: :func:`plan` binds configurations to run folders as
  :class:`Job` s; an :class:`Outcome` per job (:func:`settle`, :func:`busy`, :func:`trained`)
  makes a :class:`GridResult`; a :class:`Runner` runs a list of jobs to one.
- :mod:`~mdcsan.experiment.local`: :class:`LocalRunner`, the jobs one after another on this
  machine: :func:`run_grid` drives a :class:`Backend` (:class:`LocalBackend`: a ``mdcsan train``
  subprocess) over the jobs, so that one failing configuration does not stop the others.
- :mod:`~mdcsan.experiment.ray_runner`: :class:`RayRunner`, the jobs as concurrent tasks of a Ray
  cluster (:func:`run_grid_ray`).
- :mod:`~mdcsan.experiment.cli`: the ``mdcsan experiment`` command.
"""

from .grid import (
    AXIS_SETTINGS,
    GRID_KEYS,
    Configuration,
    expand_grid,
    load_grid,
    run_name,
    scale,
    select_tasks,
    shipped_grids,
    split_seeds,
)
from .jobs import GridResult, Job, Outcome, Runner, Status, busy, plan, settle, trained
from .local import Backend, LocalBackend, LocalRunner, run_grid
from .process import claim_lock, exit_reason, last_line, lock_owner, relay
from .ray_runner import RayRunner, run_grid_ray
from .state import RUNNABLE, Action, RunState, run_state

__all__ = [
    "AXIS_SETTINGS", "GRID_KEYS", "RUNNABLE", "Action", "Backend", "Configuration", "GridResult", "Job",
    "LocalBackend", "LocalRunner", "Outcome", "RayRunner", "RunState", "Runner", "Status", "busy", "claim_lock",
    "exit_reason", "expand_grid", "last_line", "load_grid", "lock_owner", "plan", "relay", "run_grid", "run_grid_ray",
    "run_name", "run_state", "scale", "select_tasks", "settle", "shipped_grids", "split_seeds", "trained",
]
