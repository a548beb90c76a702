"""Profile where the time of a training step goes on the CPU, by kind of kernel.

    OMP_NUM_THREADS=1 python benchmarks/profile_update.py --json benchmarks/results/profile/profile-DATE.json

By default it builds, in this one process, the Trainer that ``mdcsan bench --env Hopper-v5 --actor
mdc-san --precision fp32 --fused`` gives each of the two worker processes of a ten-seed run: five seeds
(0-4), one torch thread, fp32, the TD3 update and the actor's forward pass compiled (TorchInductor, with
its per-kernel profiler records switched on before anything compiles), the replay store of training's
capacity. It takes ``--warmup`` uniform random steps and ``--warmup-updates`` training steps (where
compilation happens), times ``--updates`` training steps without the profiler, then the same number
under ``torch.profiler`` (CPU activity). A training step is what training does per environment step:
act (the policy on the current observations, plus exploration noise), step every seed's task and store
the transitions, one TD3 update on a sampled batch.

Every profiler event's self time (its time minus its children's, so nested events count once) is
put in one category by its name (and, for eager code, by the range it runs in):

- neuron chains: TorchInductor's fused C++ kernels of the spiking layers' T-step chains, forward and
  backward (kernels ``cpp_fused_*`` whose fused operations include ``gt`` or ``lt``: the spike
  ``V > threshold`` and the pseudo-gradient window ``|V - threshold| < window``; nothing else in the
  update compares); without ``--fused``, the eager operations inside ``run_layer_fast``'s autograd
  Functions ``DNChain`` / ``LIFChain``, forward and (hand-derived) backward;
- matmul: oneDNN / MKL matrix products (``aten::bmm``, ``mm``, ``addmm``, ``baddbmm``, ``mkldnn`` /
  ``onednn`` ops, and the compiled graphs' extern kernels ``aoti_torch_cpu_bmm_out`` and the like);
- elementwise (other): the other fused C++ kernels (ReLU, bias adds, losses, encoder, decoder, ...)
  and eager elementwise, reduction, copy, random and indexing operations;
- Adam: ``aten::_fused_adam_`` and the step counts' ``aten::_foreach_add_``, with all they call (on
  the CPU the list add loops over per-tensor ``add_`` calls);
- Polyak: ``aten::_foreach_lerp_``, the target networks' average, with its per-tensor ``lerp_`` calls;
- dispatch / Python / Dynamo: the rest of the update's wall time, inside no kernel above, also split
  by kind: Dynamo's cache lookup (its guards), the compiled graphs' wrappers, autograd nodes and
  Functions, aten events that are no kernel (allocations, views, composites), and the unrecorded rest
  (Python, the dispatcher, the profiler);
- replay sample (inside the update), acting and environment: whole ranges (what runs in
  ``ReplayStore.sample``, ``Collector.act`` and ``Collector.step``), each also split by the categories
  above in a second table.

Names that match no pattern are counted as "unclassified" and listed, so that the patterns can be
checked. The shares add up to 100% of the step by construction (the remainders); the check line
shows that the self times under each phase add up to its wall time (the events nest, nothing counts
twice). The profiler's own cost per recorded event inflates the profiled times, dispatch and the
small eager operations above all: a second column keeps the kernels' profiled times but takes the
whole ranges and the remainders from the unprofiled steps.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch.autograd.profiler_util import FunctionEvent
from torch.profiler import ProfilerActivity, profile, record_function

from mdcsan.bench import bench_config
from mdcsan.config import TrainConfig, add_flags, given_settings
from mdcsan.errors import UserError
from mdcsan.machine import cpu_model
from mdcsan.train import Trainer, prepare_run

#: Label prefix of the profiler ranges this script opens.
LABEL = "profile_update::"
#: The phases of a training step, each a labelled range; ``sample`` lies inside ``update``.
PHASES = ("act", "env", "update", "sample")
#: This script's defaults for the training settings it takes (the rest are mdcsan bench's).
DEFAULTS: dict[str, Any] = {"env": "Hopper-v5", "actor": "mdc-san", "seeds": [0, 1, 2, 3, 4], "precision": "fp32",
                            "fused": True}
SETTINGS = ("env", "actor", "coding", "neuron", "seeds", "batch_size", "buffer_size", "precision", "fused")

# ----- categories ------------------------------------------------------------------------------

CHAIN, MATMUL, ELEMENTWISE, ADAM, POLYAK = "neuron chains", "matmul (oneDNN/MKL)", "elementwise (other)", "Adam", \
    "Polyak"
UNCLASSIFIED, DISPATCH = "unclassified", "dispatch / Python / Dynamo"
KERNEL_CATEGORIES = (CHAIN, MATMUL, ELEMENTWISE, ADAM, POLYAK, UNCLASSIFIED)
#: Recorded events that are no kernel, by kind; with the unrecorded Python between events, they make
#: up the dispatch remainder.
GUARDS, WRAPPERS, AUTOGRAD, ATEN_OVERHEAD = ("overhead: Dynamo cache lookup (guards)",
                                             "overhead: compiled-graph wrappers",
                                             "overhead: autograd nodes and Functions",
                                             "overhead: aten non-kernel ops")
OVERHEAD_KINDS = (GUARDS, WRAPPERS, AUTOGRAD, ATEN_OVERHEAD)
PYTHON = "overhead: unrecorded (Python, dispatcher, profiler)"

#: TorchInductor's C++ kernels: ``[graph_N_]cpp_fused_<the fused operations>_<index>``.
FUSED_KERNEL = re.compile(r"^(?:graph_\d+_)?cpp_fused_(?P<ops>.*?)(?:_\d+)?$")
#: Operations in a fused kernel's name that only the neuron chains have (spike, pseudo-gradient).
CHAIN_OPS = {"gt", "lt"}
#: Matrix products: eager aten ops, the compiled graphs' extern kernels (``aoti_torch_cpu_*_out``
#: of the C++ wrapper), oneDNN ops.
MATMUL_NAME = re.compile(r"^(?:aten::(?:mm|bmm|addmm|baddbmm|addbmm|addmv|mv|dot|_addmm_activation)"
                         r"|aoti_torch_cpu_(?:mm|bmm|addmm|baddbmm|addbmm)(?:_out)?"
                         r"|extern_kernels\.(?:mm|bmm|addmm|baddbmm)"
                         r"|.*(?:mkldnn|onednn|_linear_pointwise).*)$")
#: Adam: the fused kernel, the step counts' list add, ``Optimizer.step`` (the first steps); each
#: with everything it calls.
ADAM_NAME = re.compile(r"^(?:aten::(?:_fused_adam_?|_foreach_add_)|Optimizer\.step#.*)$")
#: Polyak averaging: the list lerp, with the per-tensor ``lerp_`` it calls on the CPU.
POLYAK_NAME = re.compile(r"^aten::_foreach_lerp_?$")
#: Ranges whose eager compute operations are neuron chains (without --fused): the forward calls of
#: ``run_layer_fast``'s autograd Functions and their backward nodes.
CHAIN_RANGE = re.compile(r"_(?:DN|LIF)Chain(?:Backward)?$")
#: Eager aten operations that compute (elementwise, reductions, copies, random draws, indexing).
ELEMENTWISE_OPS = {
    "add", "sub", "mul", "div", "rsub", "neg", "abs", "sign", "gt", "lt", "ge", "le", "eq", "ne", "where",
    "clamp", "clamp_min", "clamp_max", "minimum", "maximum", "relu", "threshold_backward", "tanh", "tanh_backward",
    "exp", "log", "pow", "sqrt", "rsqrt", "reciprocal", "sigmoid", "sigmoid_backward", "square", "lerp", "addcmul",
    "addcdiv", "mean", "sum", "prod", "amax", "amin", "max", "min", "any", "all", "var", "std", "var_mean",
    "linalg_vector_norm", "copy", "fill", "zero", "normal", "uniform", "random", "bernoulli", "stack", "cat",
    "index", "index_select", "gather", "scatter", "scatter_add", "index_put", "_index_put_impl", "masked_fill",
    "logical_not", "logical_and", "logical_or", "bitwise_not", "bitwise_and", "bitwise_or", "__and__", "__iand__",
    "__or__", "__ior__", "remainder", "fmod", "floor_divide", "isfinite", "isnan", "isinf", "nan_to_num", "flip",
    "roll", "repeat", "diag_embed", "mse_loss", "mse_loss_backward", "sum_to_size", "floor", "ceil", "round",
    "trunc", "exp2", "expm1", "log1p", "erf", "softplus", "_foreach_mul", "_foreach_add", "_foreach_sub",
    "_foreach_div", "_foreach_copy", "_foreach_zero", "cumsum", "sort", "topk", "argmax", "argmin", "nonzero",
}
#: Aten events that are no kernel: allocations, views, factories and composites (whose children
#: compute), dtype and device moves (whose ``copy_`` computes).
OVERHEAD_OPS = {
    "empty", "empty_strided", "empty_like", "as_strided", "view", "_reshape_alias", "reshape", "_unsafe_view",
    "t", "transpose", "permute", "expand", "expand_as", "unsqueeze", "squeeze", "select", "slice", "narrow",
    "split", "split_with_sizes", "unbind", "chunk", "detach", "alias", "resize", "set", "lift_fresh", "lift",
    "contiguous", "_local_scalar_dense", "item", "is_nonzero", "to", "_to_copy", "result_type", "view_as",
    "flatten", "unflatten", "numpy_T", "clone", "zeros", "zeros_like", "ones", "ones_like", "full", "full_like",
    "new_zeros", "new_empty", "new_empty_strided", "new_ones", "new_full", "scalar_tensor", "rand", "randn",
    "rand_like", "randn_like", "randint", "randint_like", "matmul", "linear", "einsum",
    "_has_compatible_shallow_copy_type", "broadcast_tensors", "resolve_conj", "resolve_neg", "_conj", "conj",
    "type_as", "_copy_from", "cpu", "numpy", "tensor", "from_numpy", "as_tensor", "arange", "stride", "size",
    "unfold", "slice_backward", "select_backward",
}
GUARDS_NAME = re.compile(r"^TorchDynamo Cache Lookup$")
WRAPPERS_NAME = re.compile(r"^(?:Torch-Compiled Region|CompiledFunction|## Call CompiledFxGraph|AOTDispatcher"
                           r"|Pregraph bytecode|Postgraph bytecode|TorchDynamo)")
#: Autograd's nodes, and the forward calls of mdcsan's autograd Functions (the Python of their forward).
AUTOGRAD_NAME = re.compile(r"^autograd::|Backward\d*$|^detach$|^_(?:DN|LIF)Chain$|^_ReLU$")


def aten_base(name: str) -> str | None:
    """``add`` for ``aten::add`` and ``aten::add_``; None for a name that is no aten operation."""
    if not name.startswith("aten::"):
        return None
    base = name[len("aten::"):]
    return base[:-1] if base.endswith("_") and not base.endswith("__") else base


def range_category(name: str) -> str | None:
    """The category an event's name gives everything it calls, if any: Adam's and Polyak's list
    operations (their per-tensor calls and copies), and the neuron chains' eager ranges (their
    compute operations)."""
    if ADAM_NAME.match(name):
        return ADAM
    if POLYAK_NAME.match(name):
        return POLYAK
    if CHAIN_RANGE.search(name):
        return CHAIN
    return None


def classify(name: str, inside: str | None = None) -> str:
    """The category of an event's self time, from its name and the innermost :func:`range_category`
    of the events it runs in (``inside``): a kernel category, an ``OVERHEAD_KINDS`` kind for events
    that are no kernel, ``PYTHON`` for this script's ranges, or ``UNCLASSIFIED``."""
    if inside in (ADAM, POLYAK):
        return inside
    own = range_category(name)
    if own in (ADAM, POLYAK):
        return own
    fused = FUSED_KERNEL.match(name)
    if fused:
        return CHAIN if CHAIN_OPS & set(fused.group("ops").split("_")) else ELEMENTWISE
    if MATMUL_NAME.match(name):
        return MATMUL
    if name.startswith(LABEL):
        return PYTHON
    if GUARDS_NAME.match(name):
        return GUARDS
    if WRAPPERS_NAME.match(name):
        return WRAPPERS
    if AUTOGRAD_NAME.search(name):
        return AUTOGRAD
    base = aten_base(name)
    if base in OVERHEAD_OPS:
        return ATEN_OVERHEAD
    if base in ELEMENTWISE_OPS:
        return CHAIN if inside == CHAIN else ELEMENTWISE
    return UNCLASSIFIED


# ----- the training steps --------------------------------------------------------------------


def label(name: str) -> record_function:
    return record_function(LABEL + name)


def build_trainer(settings: dict[str, Any], warmup: int, run_dir: Path) -> Trainer:
    """The Trainer :func:`mdcsan.bench.benchmark` builds for these settings (``settings``: the
    TrainConfig fields of :data:`SETTINGS`): no evaluation or log rows in the way, ``warmup``
    uniform random steps before the policy acts and updates begin."""
    return prepare_run(bench_config(warmup, **settings, device="cpu"), run_dir)


def training_step(trainer: Trainer, times: dict[str, float] | None = None) -> None:
    """One training step as ``mdcsan bench`` times it (``_measure``): act, step the tasks, one
    update on a sampled batch once the random phase is over; each phase in a labelled profiler
    range, its wall time added to ``times`` (if given; the sample's also apart)."""
    cfg, td3 = trainer.cfg, trainer.algorithm
    t0 = time.perf_counter()
    with label("step"):
        with label("act"):
            a, _ = trainer.collect.act(trainer.acting, trainer.algorithm.explore, trainer.step)
        t1 = time.perf_counter()
        with label("env"):
            trainer.collect.step(a, trainer.step + 1)
        trainer.step += 1
        t2 = time.perf_counter()
        ts = t2
        if trainer.step > cfg.start_steps:
            with label("update"):
                with label("sample"):
                    batch = trainer.replay.sample(cfg.batch_size)
                ts = time.perf_counter()
                td3.update(batch)
    t3 = time.perf_counter()
    if times is not None:
        for key, dt in (("act", t1 - t0), ("env", t2 - t1), ("update", t3 - t2), ("sample", ts - t2),
                        ("step", t3 - t0)):
            times[key] += dt


def compiled_graphs() -> int:
    """Graphs Dynamo has compiled in this process so far (0 where its counters are not there)."""
    try:
        from torch._dynamo.utils import counters
    except ImportError:
        return 0
    return int(counters["stats"].get("unique_graphs", 0))


# ----- the profile's arithmetic --------------------------------------------------------------


def split_events(events: list[FunctionEvent]) -> dict[str, Any]:
    """Self time (µs) by phase and category and by (phase, name, category), and the phases' wall times
    (inclusive) and counts. Each event belongs to the innermost phase range it runs in (``loop``:
    in a step but in no phase; ``none``: outside the steps)."""
    by_cat: dict[str, dict[str, float]] = {p: collections.defaultdict(float) for p in (*PHASES, "loop", "none")}
    by_name: dict[tuple[str, str, str], list[Any]] = {}
    wall: dict[str, float] = collections.defaultdict(float)
    count: dict[str, int] = collections.defaultdict(int)
    memo: dict[int, tuple[str, str | None]] = {}

    def context(evt: FunctionEvent | None) -> tuple[str, str | None]:
        """(innermost phase, innermost :func:`range_category`) of the events ``evt`` runs in,
        itself included."""
        if evt is None:
            return "none", None
        key = id(evt)
        if key not in memo:
            phase, inside = context(evt.cpu_parent)
            name = evt.name
            if name.startswith(LABEL):
                tail = name[len(LABEL):]
                phase = tail if tail in PHASES else "loop" if tail == "step" else phase
            memo[key] = (phase, range_category(name) or inside)
        return memo[key]

    cpu = torch.autograd.DeviceType.CPU
    for evt in sorted(events, key=lambda e: e.time_range.start):  # parents before children
        if evt.is_async or evt.device_type != cpu:
            continue
        phase, _ = context(evt)
        inside = context(evt.cpu_parent)[1]
        own = evt.self_cpu_time_total
        if evt.name.startswith(LABEL):
            tail = evt.name[len(LABEL):]
            if tail in (*PHASES, "step"):
                wall[tail] += evt.cpu_time_total
                count[tail] += 1
        cat = classify(evt.name, inside)
        by_cat[phase][cat] += own
        if cat in KERNEL_CATEGORIES:
            entry = by_name.setdefault((phase, evt.name, cat), [0.0, 0])
            entry[0] += own
            entry[1] += 1
    return {"by_cat": by_cat, "by_name": by_name, "wall": wall, "count": count}


def summarise(split: dict[str, Any], plain: dict[str, float], steps: int, top: int) -> dict[str, Any]:
    """The figures in ms per step. ``rows``: the update's own categories (kernels, and the
    dispatch remainder: its wall time outside the sample minus its kernels), the sample, acting,
    the environment and the loop, as profiled and as ``corrected`` by the unprofiled wall times
    ``plain`` (ms per step; the kernels as profiled, the remainders from the unprofiled walls).
    ``dispatch_split``: the profiled remainder by kind of recorded event. ``phase_splits``: the
    whole-range phases split the same way."""
    by_cat, wall, ms = split["by_cat"], split["wall"], 1e-3 / steps
    w = {k: wall[k] * ms for k in (*PHASES, "step")}
    kernels = {c: by_cat["update"].get(c, 0.0) * ms for c in KERNEL_CATEGORIES}
    ksum = sum(kernels.values())
    update_own, plain_own = w["update"] - w["sample"], plain["update"] - plain["sample"]
    rows = [(f"update: {c}", v, v) for c, v in kernels.items()]
    rows.append((f"update: {DISPATCH}", update_own - ksum, plain_own - ksum))
    rows.append(("update: replay sample", w["sample"], plain["sample"]))
    rows += [("acting", w["act"], plain["act"]), ("environment", w["env"], plain["env"]),
             ("loop (outside act / env / update)", w["step"] - w["act"] - w["env"] - w["update"],
              plain["step"] - plain["act"] - plain["env"] - plain["update"])]
    table = [{"category": name, "ms_per_step": round(v, 4), "share": round(v / w["step"], 4),
              "corrected_ms_per_step": round(c, 4), "corrected_share": round(c / plain["step"], 4)}
             for name, v, c in rows]
    recorded = {k: by_cat["update"].get(k, 0.0) * ms for k in OVERHEAD_KINDS}
    dispatch_split = {**recorded, PYTHON: update_own - ksum - sum(recorded.values())}
    phases = {}
    for phase in ("act", "env", "sample"):
        split_k = {c: by_cat[phase].get(c, 0.0) * ms for c in KERNEL_CATEGORIES}
        split_k[DISPATCH] = w[phase] - sum(split_k.values())
        phases[phase] = {"wall_ms": round(w[phase], 4), **{c: round(v, 4) for c, v in split_k.items()}}
    listed = sorted(((name, phase, cat, t, n) for (phase, name, cat), (t, n) in split["by_name"].items()),
                    key=lambda r: -r[3])
    # the self times of the events under a phase's range add up to its wall time when they nest
    own_wall = {"act": w["act"], "env": w["env"], "sample": w["sample"], "update": update_own,
                "loop": w["step"] - w["act"] - w["env"] - w["update"]}
    check = {p: round(sum(by_cat[p].values()) * ms - v, 4) for p, v in own_wall.items()}
    return {
        "steps": steps, "step_ms": round(w["step"], 4), "plain_step_ms": round(plain["step"], 4), "rows": table,
        "share_total": round(sum(r["share"] for r in table), 4),
        "corrected_share_total": round(sum(r["corrected_share"] for r in table), 4),
        "dispatch_split": {k: round(v, 4) for k, v in dispatch_split.items()},
        "phase_splits": phases,
        "top_kernels": [{"name": name, "phase": phase, "category": cat, "ms_per_step": round(t * ms, 4),
                         "calls_per_step": round(n / steps, 2), "share": round(t * ms / w["step"], 4)}
                        for name, phase, cat, t, n in listed[:top]],
        "unclassified": [{"name": name, "phase": phase, "ms_per_step": round(t * ms, 4),
                          "calls_per_step": round(n / steps, 2)}
                         for name, phase, cat, t, n in listed if cat == UNCLASSIFIED][:top],
        "self_minus_wall_ms": check,
        "outside_steps_ms": round(sum(by_cat["none"].values()) * ms, 4),
        "phase_counts": dict(split["count"]),
    }


def format_report(r: dict[str, Any]) -> str:
    s, cfg, plain = r["summary"], r["config"], r["unprofiled_ms_per_step"]
    lines = [f"{cfg['env']} {cfg['actor']} x{len(cfg['seeds'])} seeds, {cfg['precision']}, fused={cfg['fused']}, "
             f"{cfg['threads']} thread(s), batch {cfg['batch_size']}, replay {cfg['buffer_size']}/seed; "
             f"torch {r['torch']}, {r['cpu']}",
             f"warm-up {r['warmup_s']:.1f} s; {s['steps']} steps timed, then {s['steps']} profiled",
             "unprofiled, ms per step: " + ", ".join(f"{k} {v:.3f}" for k, v in plain.items()),
             "",
             "profiled: the profiled wall times; corrected: the same kernels, the remainders and whole ranges from",
             "the unprofiled wall times (the profiler's cost per event lands mostly in dispatch and the small ops)",
             f"{'category':<44} {'profiled ms':>11} {'share':>6}  {'corrected ms':>12} {'share':>6}"]
    for row in s["rows"]:
        lines.append(f"{row['category']:<44} {row['ms_per_step']:>11.3f} {100 * row['share']:>5.1f}%  "
                     f"{row['corrected_ms_per_step']:>12.3f} {100 * row['corrected_share']:>5.1f}%")
    lines.append(f"{'total (one training step)':<44} {s['step_ms']:>11.3f} {100 * s['share_total']:>5.1f}%  "
                 f"{s['plain_step_ms']:>12.3f} {100 * s['corrected_share_total']:>5.1f}%")
    corrected = {row["category"]: row["corrected_ms_per_step"] for row in s["rows"]}
    if corrected[f"update: {DISPATCH}"] < 0:
        lines.append("note: the unprofiled update took less than its profiled kernels (a machine whose speed "
                     "drifts: more --updates, a quieter machine)")
    lines += ["", "the update's dispatch remainder (profiled), by kind of recorded event, ms per step:"]
    for k, v in s["dispatch_split"].items():
        lines.append(f"  {k:<54} {v:>8.3f}")
    cats = (*KERNEL_CATEGORIES, DISPATCH)
    heads = ("chains", "matmul", "elementwise", "Adam", "Polyak", "unclass.", "dispatch")
    lines += ["", "the whole-range phases split the same way (profiled), ms per step:",
              f"  {'phase':<14} {'wall':>8} " + " ".join(f"{h:>11}" for h in heads)]
    for phase, name in (("act", "acting"), ("env", "environment"), ("sample", "replay sample")):
        p = s["phase_splits"][phase]
        lines.append(f"  {name:<14} {p['wall_ms']:>8.3f} " + " ".join(f"{p[c]:>11.3f}" for c in cats))
    lines += ["", f"top {len(s['top_kernels'])} kernels by self time (profiled):",
              f"{'ms/step':>8} {'share':>6} {'calls':>6}  {'phase':<7}{'category':<21}name"]
    for k in s["top_kernels"]:
        lines.append(f"{k['ms_per_step']:>8.3f} {100 * k['share']:>5.1f}% {k['calls_per_step']:>6.1f}  "
                     f"{k['phase']:<7}{k['category']:<21}{k['name']}")
    lines.append("")
    if s["unclassified"]:
        lines.append("unclassified names (check the patterns):")
        for k in s["unclassified"]:
            lines.append(f"{k['ms_per_step']:>8.3f} ms {k['calls_per_step']:>6.1f} calls  {k['phase']:<7}{k['name']}")
    else:
        lines.append("unclassified names: none")
    lines.append("check: self times minus wall per phase, ms per step (0 when the events nest): "
                 + ", ".join(f"{k} {v:+.4f}" for k, v in s["self_minus_wall_ms"].items())
                 + f"; events outside the steps {s['outside_steps_ms']:.4f}")
    return "\n".join(lines)


# ----- the command -------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="profile_update.py", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Profile where a training step's time goes on the CPU, by kind of kernel: neuron chains, "
        "matrix products, other elementwise kernels, Adam, Polyak averaging, dispatch / Python / Dynamo "
        "overhead (the update's wall time in no kernel), the replay sample, acting and the environment. "
        "Defaults: one worker of a default ten-seed mdcsan bench run on a 2-core CPU: Hopper-v5, mdc-san, "
        "seeds 0-4, fp32, --fused, 1 thread, training's replay capacity; 300 random steps and 100 warm-up "
        "updates, then 200 steps timed without and 200 profiled.",
        epilog="Run:\n" + (__doc__ or "").split("\n\n", 1)[1])
    add_flags(p, list(SETTINGS), defaults=DEFAULTS,
              helps={"seeds": "seeds trained together in this one process",
                     "fused": "compile the TD3 update and the actor's forward pass, as long training runs do "
                     "(the first updates compile: minutes cold; the kernel records change the code, so a cache "
                     "warmed without them does not serve)",
                     "precision": "fp32 or bf16-mixed"})
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1, as a worker of 2 on 2 cores)")
    p.add_argument("--warmup", type=int, default=300,
                   help="uniform random steps before the policy acts and updates begin (default 300; at least "
                   "the batch size)")
    p.add_argument("--warmup-updates", type=int, default=100,
                   help="training steps before the timed ones, where compilation happens (default 100)")
    p.add_argument("--updates", type=int, default=200,
                   help="training steps timed without the profiler, then as many profiled (default 200; even, as "
                   "the actor updates every other step)")
    p.add_argument("--top", type=int, default=15, help="kernels listed by self time (default 15)")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON to OUT")
    p.add_argument("--trace", type=Path, metavar="OUT.json", help="write the profile as a Chrome trace to OUT.json")
    return p


def profile_run(args: argparse.Namespace, settings: dict[str, Any]) -> dict[str, Any]:
    import torch._inductor.config as inductor_config

    # the records are written into the kernels' code: on before anything compiles
    inductor_config.cpp.enable_kernel_profile = True
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory(prefix="mdcsan-profile-") as tmp:
        trainer = build_trainer(settings, args.warmup, Path(tmp))
        try:
            return _measure(trainer, args)
        finally:
            trainer.close()


def _measure(trainer: Trainer, args: argparse.Namespace) -> dict[str, Any]:
    start = time.perf_counter()
    for _ in range(args.warmup + args.warmup_updates):
        training_step(trainer)
    warm_s = time.perf_counter() - start
    graphs = compiled_graphs()
    times: dict[str, float] = collections.defaultdict(float)
    for _ in range(args.updates):
        training_step(trainer, times)
    plain = {k: v / args.updates * 1e3 for k, v in times.items()}
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(args.updates):
            training_step(trainer)
    if compiled_graphs() != graphs:
        print(f"warning: {compiled_graphs() - graphs} graphs compiled after the warm-up; raise --warmup-updates",
              file=sys.stderr)
    if args.trace:
        prof.export_chrome_trace(str(args.trace))
    summary = summarise(split_events(list(prof.events())), plain, args.updates, args.top)
    if summary["phase_counts"].get("update", 0) != args.updates:
        raise UserError(f"profiled {summary['phase_counts'].get('update', 0)} updates, expected {args.updates}")
    cfg = trainer.cfg
    return {
        "config": {"env": cfg.env, "actor": cfg.actor, "coding": trainer.actor.options.get("coding"),
                   "neuron": trainer.actor.options.get("neuron"), "seeds": cfg.seeds, "precision": cfg.precision,
                   "fused": cfg.use_fused(), "threads": torch.get_num_threads(), "batch_size": cfg.batch_size,
                   "buffer_size": cfg.buffer_size, "warmup": args.warmup, "warmup_updates": args.warmup_updates,
                   "updates": args.updates},
        "torch": torch.__version__, "cpu": cpu_model(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "warmup_s": round(warm_s, 1), "unprofiled_ms_per_step": {k: round(v, 4) for k, v in plain.items()},
        "summary": summary,
    }



def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.updates < 1 or args.warmup_updates < 2:
        raise SystemExit("--updates must be at least 1 and --warmup-updates at least 2 (critic and actor compile)")
    defaults = TrainConfig()
    settings = {**{k: getattr(defaults, k) for k in SETTINGS}, **DEFAULTS, **given_settings(args)}
    if args.warmup < settings["batch_size"]:
        raise SystemExit(f"--warmup must be at least the batch size ({settings['batch_size']})")
    try:
        result = profile_run(args, settings)
    except UserError as err:
        print(f"profile_update.py: {err}", file=sys.stderr)
        return 1
    print(format_report(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
