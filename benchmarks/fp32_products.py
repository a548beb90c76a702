"""How fast is each way of doing the matrix products of a multi-seed TD3 update, in fp32, one thread?

    OMP_NUM_THREADS=1 python benchmarks/fp32_products.py --actor mdc-san --json benchmarks/results/fp32/mdcsan-DATE.json
    OMP_NUM_THREADS=1 python benchmarks/fp32_products.py --actor dan --json benchmarks/results/fp32/dan-DATE.json

First it finds the products: it builds the Trainer that ``mdcsan bench`` builds (Hopper-v5, seeds 0-4,
fp32, batch 100; a small replay store, which changes no shape) but with the eager update
(``fused=False``), fills the replay with ``--warmup`` uniform random steps, makes ``--warmup-updates``
updates, then records every matrix-product operation (``aten::bmm``, ``baddbmm``, ``mm``, ``addmm``,
... as the dispatcher sees them below autograd, backward products included) of ``--record-updates``
updates (an even number: the actor updates every other step) with a ``TorchDispatchMode``: the
operation, its inputs' shapes and strides (transposed views as autograd passes them) and its scalars.
Each distinct (operation, shapes, strides) is a case; its count is per training step (one update).

Then, for each case, in one thread (``torch.set_num_threads(1)``), fp32, it times (median of
``--repeats`` measurements, each of enough calls for ``--min-time`` seconds, after a warm-up; the
methods interleaved in each round, against the drift of a loaded machine) and prints µs per call
and GFLOP/s (2 * batch * M * N * K flops per call):

- a: the recorded eager operation on inputs with the recorded strides;
- b: the same on contiguous inputs; the copies (``.contiguous()`` of the non-contiguous inputs) are
  timed apart (column ``copy``), so b + copy is what copying first would cost;
- c: a Python loop of ``torch.mm`` / ``torch.addmm`` over the leading (seed) axis, each into its
  slice of a preallocated output (3-d products only);
- d: ``torch.compile`` (static shapes) of a function doing just that product, default TorchInductor
  settings (an extern call of the aten kernel);
- e: the same with ``options={"max_autotune": True, "max_autotune_gemm_backends": "CPP,ATEN"}``
  (TorchInductor's own C++ GEMM template for the CPU competes with aten's kernel); the generated
  code tells which one won (column ``code of``: ``CPP`` template, ``ATEN`` extern call, ``fused``
  loop), and the autotune log gives each candidate's time as Inductor measured it;
- f: d with ``cpp_wrapper`` on, as ``mdcsan.torch_ops.compile_static`` compiles the update (the C++
  wrapper calls ``aoti_torch_cpu_bmm_out`` and the like, no Python between kernels);
- g: max-autotune with the C++ template alone (``max_autotune_gemm_backends: "CPP"``): the
  template's own time where it would lose to aten in e; no result where it declines the case (it
  takes only row-major first factors).

f and g are not in the default ``--methods``. ``--list`` prints the cases and stops.

``--busy-cores K`` keeps K other cores busy while it times: K processes of one thread each run the
products kept when compiled, eagerly, over and over, as the other workers of a training run do on
their cores (K = 1 for a ten-seed run's two workers on 2 cores): the cores share the chip's caches,
memory and clock. The report ends with the bound the products put on a worker: its seeds over the
time its products take a step (method a, those kept when compiled), in seed-steps per second,
what the worker would reach if nothing but its products took time.

A compiled function's call costs Dynamo's guards and AOTAutograd's wrapper on top of its kernel
(tens of µs; more on a loaded machine), which the products inside the compiled update do not pay:
each compiled method is also timed through its generated graph's ``call`` (loaded from the code
Inductor wrote; columns ``d.call`` ...: the output's allocation and the kernel), the fair figure
for the compiled update.

Every method's result is checked against eager (a) within a relative 1e-5 (max |diff| / max |a|).
The totals are the products' time per training step with each method: the sum over cases of count
x time, next to the profile's (``benchmarks/profile_update.py``, the compiled update) extern-product
time: 28.7 ms per step for mdc-san, 15.8 ms for dan (5 seeds, Hopper-v5, one thread).

The compiled update is one graph of forward and backward pass (``torch.func.grad_and_value``).
TorchInductor makes a ``bmm`` with M, N or K of 1 a fused multiply(-and-sum) loop (column ``ext``:
n); the others stay products, 16.5 calls per step for mdc-san and 16.0 for dan, as many as the
profile counts. It may still lay a product's operands out otherwise than autograd does: the eager
cases are the same products, not necessarily the same calls; totals ``ext only`` are the ones to
set against the profile. Max-autotune compiles slowly (seconds a case, benchmarking its
candidates): try ``--methods a b c d`` first.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
import logging
import math
import multiprocessing
import os
import re
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from mdcsan.bench import bench_config
from mdcsan.machine import cpu_model
from mdcsan.train import Trainer, prepare_run

#: Matrix-product operations recorded (the overload packets' names; ``matmul`` and ``linear`` are
#: composite and reach the dispatcher as these).
PRODUCT_OPS = ("bmm", "baddbmm", "mm", "addmm", "addbmm", "mv", "addmv", "dot", "_addmm_activation")
#: The extern-product time per training step of the profile of the compiled update (ms; 5 seeds,
#: Hopper-v5, fp32, one thread): benchmarks/results/profile/profile-*-5seeds-2026-12-21.json.
PROFILE_MS = {"mdc-san": 28.7, "dan": 15.8}
METHODS = {
    "a": "eager, recorded strides",
    "b": "eager, contiguous inputs",
    "c": "loop of torch.mm over seeds",
    "d": "torch.compile, default",
    "e": "torch.compile, max_autotune CPP,ATEN",
    "f": "torch.compile, default + cpp_wrapper",
    "g": "torch.compile, max_autotune CPP only",
}
DEFAULT_METHODS = ("a", "b", "c", "d", "e")
COMPILE_OPTIONS: dict[str, dict[str, Any]] = {
    "d": {},
    "e": {"max_autotune": True, "max_autotune_gemm_backends": "CPP,ATEN"},
    "f": {"cpp_wrapper": True},
    "g": {"max_autotune": True, "max_autotune_gemm_backends": "CPP"},
}
#: The methods that autotune (their compile runs with Inductor's caches off, so that the autotune
#: log shows every candidate's time).
AUTOTUNED = ("e", "g")
#: Suffix of a compiled method's timing through its generated graph's ``call`` (no Dynamo guards,
#: no AOTAutograd wrapper: what the product costs inside a larger compiled graph).
GRAPH = ".call"
#: Relative tolerance of every method's result against eager: max |diff| / max |eager|.
RTOL = 1e-5


# ----- the products of an update ---------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One distinct product: the operation (``bmm``, ``baddbmm``, ...), its tensor inputs' shapes and
    strides in argument order, and its other arguments (``beta``, ``alpha``; as a sorted tuple)."""

    op: str
    shapes: tuple[tuple[int, ...], ...]
    strides: tuple[tuple[int, ...], ...]
    scalars: tuple[tuple[str, float], ...] = ()

    @property
    def operands(self) -> tuple[int, int]:
        """Indices of the two factors among the tensor inputs (after the added term, if any)."""
        return (1, 2) if self.op in ("baddbmm", "addmm", "addbmm", "addmv", "_addmm_activation") else (0, 1)

    def flops(self) -> int:
        """2 x the multiply-adds of one call."""
        i, j = self.operands
        a, b = self.shapes[i], self.shapes[j]
        return 2 * math.prod(a) * (b[-1] if len(b) >= 2 and self.op not in ("mv", "addmv", "dot") else 1)

    def extern_when_compiled(self) -> bool:
        """Whether TorchInductor's CPU lowering keeps it a product (an extern call, or the C++
        template): a ``bmm`` with K = 1 becomes a broadcast multiply (its decomposition), one with
        M = 1 or N = 1 a multiply and sum (``tuned_bmm``), fused into the loops around them."""
        if self.op != "bmm":
            return True
        (_, m, k), n = self.shapes[0], self.shapes[1][2]
        return min(m, n, k) > 1

    def label(self) -> str:
        def one(shape: tuple[int, ...], stride: tuple[int, ...]) -> str:
            dense = all(s == c for n, s, c in zip(shape, stride, contiguous_strides(shape), strict=True) if n > 1)
            return "x".join(map(str, shape)) + ("" if dense else "[" + ",".join(map(str, stride)) + "]")

        text = f"{self.op}(" + ", ".join(one(s, t) for s, t in zip(self.shapes, self.strides, strict=True)) + ")"
        if self.scalars:
            text += " " + ",".join(f"{k}={v:g}" for k, v in self.scalars)
        return text

    def layout(self) -> str:
        """The factors' layouts: N (row-major), T (a transposed view: column-major), or S (other strides)."""
        i, j = self.operands
        return "".join(matrix_layout(self.shapes[k], self.strides[k]) for k in (i, j))

    def to_json(self) -> dict[str, Any]:
        return {"op": self.op, "shapes": [list(s) for s in self.shapes], "strides": [list(s) for s in self.strides],
                "scalars": dict(self.scalars), "layout": self.layout(), "flops": self.flops(), "label": self.label(),
                "extern_when_compiled": self.extern_when_compiled()}


def contiguous_strides(shape: Sequence[int]) -> tuple[int, ...]:
    strides, step = [], 1
    for n in reversed(shape):
        strides.append(step)
        step *= max(n, 1)
    return tuple(reversed(strides))


def matrix_layout(shape: tuple[int, ...], stride: tuple[int, ...]) -> str:
    if len(shape) < 2:
        return "N"
    rows, cols = shape[-2:]
    rs, cs = stride[-2:]
    if (cs == 1 or cols == 1) and (rs >= cols or rows == 1):
        return "N"
    if (rs == 1 or rows == 1) and cs >= rows:
        return "T"
    return "S"


class ProductRecorder(TorchDispatchMode):
    """Counts the matrix-product operations that reach the dispatcher while it is on, by :class:`Case`."""

    def __init__(self) -> None:
        super().__init__()
        self.counts: collections.Counter[Case] = collections.Counter()

    def __torch_dispatch__(self, func: Any, types: Any, args: tuple[Any, ...] = (), kwargs: dict[str, Any] | None = None
                           ) -> Any:
        kwargs = kwargs or {}
        name = func.overloadpacket.__name__
        if name in PRODUCT_OPS:
            tensors = [a for a in args if isinstance(a, torch.Tensor)]
            scalars = tuple(sorted((k, float(v)) for k, v in kwargs.items() if isinstance(v, (int, float))))
            if "out" in kwargs or func._overloadname not in ("default", ""):
                name = f"{name}.{func._overloadname}"
            self.counts[Case(name, tuple(tuple(t.shape) for t in tensors), tuple(tuple(t.stride()) for t in tensors),
                             scalars)] += 1
        return func(*args, **kwargs)


def build_trainer(actor: str, env: str, seeds: list[int], warmup: int, run_dir: Path) -> Trainer:
    """The Trainer ``mdcsan bench`` builds for these settings (as ``benchmarks/profile_update.py``
    does), with the eager update (``fused=False``), fp32, a replay store of 10 000 steps per seed (the
    capacity changes no shape) and ``warmup`` uniform random steps before updates begin."""
    cfg = bench_config(warmup, env=env, actor=actor, seeds=seeds, buffer_size=max(10_000, warmup),
                       precision="fp32", fused=False, device="cpu")
    return prepare_run(cfg, run_dir)


def record_products(actor: str, env: str, seeds: list[int], warmup: int, warmup_updates: int,
                    record_updates: int) -> tuple[dict[Case, float], dict[str, Any]]:
    """The products of one training step's update: {case: calls per update}, and the run's settings."""
    with tempfile.TemporaryDirectory(prefix="mdcsan-products-") as tmp:
        trainer = build_trainer(actor, env, seeds, warmup, Path(tmp))
        try:
            for _ in range(warmup):  # uniform random steps fill the replay
                a, _ = trainer.collect.act(trainer.acting, trainer.algorithm.explore, trainer.step)
                trainer.collect.step(a, trainer.step + 1)
                trainer.step += 1
            cfg, td3 = trainer.cfg, trainer.algorithm
            for _ in range(warmup_updates):
                td3.update(trainer.replay.sample(cfg.batch_size))
            recorder = ProductRecorder()
            for _ in range(record_updates):
                batch = trainer.replay.sample(cfg.batch_size)  # the sample's indexing is no product
                with recorder:
                    td3.update(batch)
            info = {"env": cfg.env, "actor": cfg.actor, "seeds": cfg.seeds, "batch_size": cfg.batch_size,
                    "precision": cfg.precision, "fused": cfg.use_fused(), "coding": trainer.actor.options.get("coding"),
                    "neuron": trainer.actor.options.get("neuron"), "policy_delay": td3.cfg.policy_delay,
                    "record_updates": record_updates}
        finally:
            trainer.close()
    counts = {case: n / record_updates for case, n in recorder.counts.items()}
    return dict(sorted(counts.items(), key=lambda kv: -kv[0].flops() * kv[1])), info


# ----- the methods ---------------------------------------------------------------------------


def make_inputs(case: Case, generator: torch.Generator) -> list[torch.Tensor]:
    """Random fp32 tensors with the case's shapes and strides (their storage just large enough)."""
    out = []
    for shape, stride in zip(case.shapes, case.strides, strict=True):
        t = torch.empty_strided(shape, stride, dtype=torch.float32)
        # fill the whole storage, whatever the strides (expanded or overlapping views included)
        flat = torch.as_strided(t, (t.untyped_storage().nbytes() // 4,), (1,))
        flat.copy_(torch.randn(flat.shape, generator=generator))
        out.append(t)
    return out


def op_call(case: Case) -> Callable[..., torch.Tensor]:
    """``fn(*tensors)``: the case's operation with its scalars."""
    name, _, overload = case.op.partition(".")
    packet = getattr(torch.ops.aten, name)
    op = getattr(packet, overload) if overload else packet.default
    scalars = dict(case.scalars)

    def call(*tensors: torch.Tensor) -> torch.Tensor:
        return op(*tensors, **scalars)

    return call


def loop_call(case: Case) -> Callable[..., torch.Tensor] | None:
    """``fn(*tensors)``: the product as a Python loop of 2-d products over the leading axis, each
    into its slice of one preallocated output; None for 2-d products."""
    scalars = dict(case.scalars)
    if case.op == "bmm":
        e, m, n = case.shapes[0][0], case.shapes[0][1], case.shapes[1][2]
        out = torch.empty(e, m, n)

        def loop_bmm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            for i in range(e):
                torch.mm(a[i], b[i], out=out[i])
            return out

        return loop_bmm
    if case.op == "baddbmm":
        e, m, n = case.shapes[1][0], case.shapes[1][1], case.shapes[2][2]
        out = torch.empty(e, m, n)

        def loop_baddbmm(c: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            cc = c.expand(e, m, n)
            for i in range(e):
                torch.addmm(cc[i], a[i], b[i], out=out[i], **scalars)
            return out

        return loop_baddbmm
    return None


def compiled_call(case: Case, method: str, index: int) -> Callable[..., torch.Tensor]:
    """The case's operation compiled by ``torch.compile`` (static shapes) with ``method``'s options,
    as a function with a code object of its own (Dynamo keeps compiled graphs per code object)."""
    call = op_call(case)

    def product(*tensors: torch.Tensor) -> torch.Tensor:
        return call(*tensors)

    name = f"product_{index}_{method}"
    product.__code__ = product.__code__.replace(co_name=name, co_qualname=name)
    return torch.compile(product, dynamic=False, fullgraph=True, options=COMPILE_OPTIONS[method] or None)


#: The generated code of an aten extern product: Python wrapper or C++ wrapper.
EXTERN = re.compile(r"extern_kernels\.(?:bmm|mm|addmm|baddbmm|addbmm)\b|aoti_torch_cpu_(?:bmm|mm|addmm|baddbmm)")
#: TorchInductor's C++ GEMM template (its micro-kernels, in the generated C++ source).
CPP_TEMPLATE = re.compile(r"micro_gemm|CppMicroGemm|cpp_bmm|cpp_CppBmmTemplate|cpp_CppGemmTemplate|"
                          r"kernel_micro_gemm|GemmTemplate")


#: A candidate's line in the autotune log: name, ms, percent of the best.
CANDIDATE = re.compile(r"^\s+(?P<name>\S+) (?P<ms>\d+(?:\.\d+)?) ms (?P<pct>\d+(?:\.\d+)?)%")


@dataclass
class Compiled:
    """What compiling one product gave."""

    out: torch.Tensor  # the result of the first call
    picked: str  # what the generated code does for the product: CPP template, ATEN extern, both, fused loop
    log: list[str]  # the autotune log's lines
    seconds: float  # compile time (the first call)
    #: the generated graph's ``call(list_of_inputs)``, loaded from its code: the product as it runs
    #: inside a larger compiled graph, without Dynamo's guards and AOTAutograd's wrapper; None if
    #: the code could not be loaded
    graph_call: Callable[[list[torch.Tensor]], Sequence[torch.Tensor]] | None


def compile_with_code(fn: Callable[..., torch.Tensor], inputs: list[torch.Tensor], autotuned: bool) -> Compiled:
    """Run ``fn`` once, compiling it, and look at its generated code. ``autotuned``: with Inductor's
    graph and autotune caches off, so that autotuning runs (and logs) here whatever earlier runs
    cached."""
    import torch._inductor.config as inductor_config
    from torch._inductor.codecache import PyCodeCache
    from torch._inductor.utils import run_and_get_code

    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    loggers = [logging.getLogger(n) for n in ("torch._inductor.select_algorithm", "torch._inductor.autotune_process")]
    for lg in loggers:
        lg.addHandler(handler)
    buf = io.StringIO()
    t = time.perf_counter()
    try:
        patch = (inductor_config.patch(fx_graph_cache=False, autotune_local_cache=False) if autotuned
                 else contextlib.nullcontext())
        with contextlib.redirect_stderr(buf), patch:
            out, codes = run_and_get_code(fn, *inputs)
    finally:
        for lg in loggers:
            lg.removeHandler(handler)
    seconds = time.perf_counter() - t
    code = "\n".join(codes)
    cpp, aten = bool(CPP_TEMPLATE.search(code)), bool(EXTERN.search(code))
    picked = "both" if cpp and aten else "CPP" if cpp else "ATEN" if aten else "fused"
    log = [line for line in (buf.getvalue() + stream.getvalue()).splitlines()
           if line.strip() and ("AUTOTUNE" in line or re.search(r"\d+\.\d+ ms", line))]
    graph_call = None
    if len(codes) == 1:
        try:
            graph_call = PyCodeCache.load(codes[0]).call
        except Exception:  # an Inductor whose generated module loads otherwise: no direct timing
            graph_call = None
    return Compiled(out, picked, log, seconds, graph_call)


def calibrate(fn: Callable[[], Any], min_time: float) -> int:
    """The number of calls of ``fn`` that last at least ``min_time`` s (measured: also a warm-up)."""
    n = 1
    while True:
        t = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t
        if dt >= min_time:
            return n
        n = max(n * 2, int(n * min_time / max(dt, 1e-9) * 1.1) + 1)


def time_calls(fn: Callable[[], Any], n: int) -> float:
    """Seconds per call over ``n`` calls."""
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def rel_error(out: torch.Tensor, ref: torch.Tensor) -> float:
    scale = ref.abs().max().item()
    return (out - ref).abs().max().item() / (scale if scale > 0 else 1.0)


@dataclass
class Result:
    index: int
    case: Case
    count: float
    us: dict[str, float] = field(default_factory=dict)  # median µs per call, by method ("copy" too)
    spread: dict[str, float] = field(default_factory=dict)  # (max - min) / median of the repeats
    error: dict[str, float] = field(default_factory=dict)
    picked: dict[str, str] = field(default_factory=dict)
    compile_s: dict[str, float] = field(default_factory=dict)
    autotune_log: dict[str, list[str]] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)  # methods that could not compile: why
    n_calls: dict[str, int] = field(default_factory=dict)  # calls per measurement

    def candidates(self, method: str) -> dict[str, float]:
        """The autotune log's candidates of ``method``: {name: ms}."""
        found = {}
        for line in self.autotune_log.get(method, []):
            if (m := CANDIDATE.match(line)):
                found[m.group("name")] = float(m.group("ms"))
        return found

    def gflops(self, method: str) -> float | None:
        us = self.us.get(method)
        return None if us is None else self.case.flops() / us * 1e-3

    def to_json(self) -> dict[str, Any]:
        return {"index": self.index, "case": self.case.to_json(), "count_per_step": self.count,
                "us_per_call": {k: round(v, 3) for k, v in self.us.items()},
                "gflops": {k: round(g, 2) for k in self.us if (g := self.gflops(k)) is not None},
                "spread": {k: round(v, 3) for k, v in self.spread.items()},
                "rel_error": self.error, "picked": self.picked,
                "compile_s": {k: round(v, 1) for k, v in self.compile_s.items()}, "autotune_log": self.autotune_log,
                "autotune_candidates_ms": {m: self.candidates(m) for m in self.autotune_log}, "failed": self.failed,
                "calls_per_measurement": self.n_calls}


def measure_case(case: Case, count: float, index: int, methods: Sequence[str], min_time: float, repeats: int,
                 verbose: bool) -> Result:
    """Time the case with each method (rounds of all methods, medians)."""
    result = Result(index, case, count)
    gen = torch.Generator().manual_seed(index)
    inputs = make_inputs(case, gen)
    call = op_call(case)
    ref = call(*inputs)
    calls: dict[str, Callable[[], Any]] = {}
    if "a" in methods:
        calls["a"] = lambda: call(*inputs)
    if "b" in methods:
        dense = [t.contiguous() for t in inputs]
        strided = [t for t in inputs if not t.is_contiguous()]
        result.error["b"] = rel_error(call(*dense), ref)
        calls["b"] = lambda: call(*dense)
        if strided:
            calls["copy"] = lambda: [t.contiguous() for t in strided]
    if "c" in methods and (loop := loop_call(case)) is not None:
        result.error["c"] = rel_error(loop(*inputs), ref)
        calls["c"] = lambda: loop(*inputs)
    for m in COMPILE_OPTIONS:
        if m not in methods:
            continue
        fn = compiled_call(case, m, index)
        try:
            comp = compile_with_code(fn, inputs, m in AUTOTUNED)
        except Exception as err:  # g where the template cannot do the product: no valid choice
            result.failed[m] = f"{type(err).__name__}: {str(err).strip().splitlines()[0] if str(err).strip() else ''}"
            if verbose:
                print(f"    {m} failed to compile: {result.failed[m][:200]}", file=sys.stderr)
            continue
        result.error[m], result.picked[m], result.compile_s[m] = rel_error(comp.out, ref), comp.picked, comp.seconds
        if comp.log:
            result.autotune_log[m] = comp.log
        if verbose:
            print(f"    compiled {m} in {comp.seconds:.1f} s: {comp.picked}", file=sys.stderr)
        calls[m] = (lambda f: lambda: f(*inputs))(fn)
        if comp.graph_call is not None:
            result.error[m + GRAPH] = rel_error(comp.graph_call(list(inputs))[0], ref)
            calls[m + GRAPH] = (lambda g: lambda: g(list(inputs)))(comp.graph_call)
    # warm-up and the number of calls per measurement
    n_calls = result.n_calls = {k: calibrate(fn, min_time) for k, fn in calls.items()}
    samples: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            samples[k].append(time_calls(fn, n_calls[k]) * 1e6)
    for k, xs in samples.items():
        med = statistics.median(xs)
        result.us[k] = med
        result.spread[k] = (max(xs) - min(xs)) / med if med > 0 else 0.0
    return result


# ----- the report ----------------------------------------------------------------------------



def case_us(r: Result, method: str) -> float:
    """µs per call of the case by ``method``; where the method cannot do it (the loop for a 2-d
    product, the template-only compile where the template declines), a's time (or b's); a
    graph's call not loaded, the compiled function's time."""
    if method == "b+copy":
        return r.us.get("b", 0.0) + r.us.get("copy", 0.0)
    for key in (method, method.removesuffix(GRAPH), "a", "b"):
        if key in r.us:
            return r.us[key]
    return 0.0


def timed_keys(results: list[Result], methods: Sequence[str]) -> list[str]:
    """The methods' timing keys: the methods, their graphs' calls, b+copy."""
    keys = list(methods)
    keys += [m + GRAPH for m in methods if any(m + GRAPH in r.us for r in results)]
    return keys + (["b+copy"] if "b" in methods else [])


def totals(results: list[Result], methods: Sequence[str], extern_only: bool = False) -> dict[str, float]:
    """ms per training step of the products with each method (its graph's call too, ``b+copy``:
    copying first); ``extern_only``: of the cases the compiled update keeps as products."""
    chosen = [r for r in results if r.case.extern_when_compiled() or not extern_only]
    return {m: sum(r.count * case_us(r, m) * 1e-3 for r in chosen) for m in timed_keys(results, methods)}


def method_name(key: str) -> str:
    if key == "b+copy":
        return "eager, contiguous inputs + the copies"
    if key.endswith(GRAPH):
        return f"{key.removesuffix(GRAPH)}'s graph, called directly"
    return METHODS[key]


def table(results: list[Result], cols: Sequence[str], picks: Sequence[str]) -> list[str]:
    head = (f"{'#':>2} {'count':>5} {'lay':>3} {'ext':>3} {'MFLOP':>7}  "
            + " ".join(f"{c + ' us':>10} {'GF/s' if c != 'copy' else '':>5}" for c in cols))
    if picks:
        head += "  code of " + "/".join(picks)
    lines = [head]
    for r in results:
        cells = []
        for c in cols:
            us, gf = r.us.get(c), r.gflops(c)
            cells.append(f"{'-':>10} {'':>5}" if us is None else f"{us:>10.1f} {'':>5}" if c == "copy"
                         else f"{us:>10.1f} {gf:>5.1f}")
        row = (f"{r.index:>2} {r.count:>5g} {r.case.layout():>3} {'y' if r.case.extern_when_compiled() else 'n':>3} "
               f"{r.case.flops() * 1e-6:>7.2f}  " + " ".join(cells))
        if picks:
            row += "  " + "/".join(r.picked.get(m, "failed" if m in r.failed else "-") for m in picks)
        lines.append(row)
    return lines


def format_report(report: dict[str, Any], results: list[Result], methods: Sequence[str]) -> str:
    info = report["config"]
    ext = [r for r in results if r.case.extern_when_compiled()]
    lines = [f"{info['env']} {info['actor']} x{len(info['seeds'])} seeds, batch {info['batch_size']}, fp32, "
             f"{report['threads']} thread; torch {report['torch']}, {report['cpu']}",
             f"{len(results)} distinct products timed: {sum(r.count for r in results):g} calls and "
             f"{sum(r.count * r.case.flops() for r in results) * 1e-9:.3f} GFLOP per training step (eager update, "
             f"{info['record_updates']} updates recorded), of which the compiled update keeps "
             f"{sum(r.count for r in ext):g} calls as products (column ext); min-time {report['min_time']} s, "
             f"{report['repeats']} repeats, medians",
             "", "methods: " + "; ".join(f"{m} = {METHODS[m]}" for m in methods)
             + ("; copy = .contiguous() of the strided inputs" if "b" in methods else ""),
             "layout: the factors', N row-major, T transposed view, S other strides; ext: kept a product when "
             "compiled (else Inductor makes it a fused multiply(-and-sum) loop)", ""]
    picks = [m for m in methods if m in COMPILE_OPTIONS]
    lines += table(results, list(methods) + (["copy"] if "b" in methods else []), picks)
    graphs = [m + GRAPH for m in picks if any(m + GRAPH in r.us for r in results)]
    if graphs:
        lines += ["", "the compiled graphs' call() directly, without Dynamo's guards and AOTAutograd's wrapper (the "
                  "product as it runs inside a larger compiled graph, as in the compiled update):"]
        lines += table(results, ["a", *graphs] if "a" in methods else graphs, picks)
    lines += ["", "cases (shape[strides where not row-major]):"]
    for r in results:
        lines.append(f"{r.index:>2} {r.case.label()}")
    bad = [(r.index, m, e) for r in results for m, e in r.error.items() if not e <= RTOL]
    worst = max((e for r in results for e in r.error.values()), default=0.0)
    lines += ["", f"results against eager (a): worst relative error (max |diff| / max |a|) {worst:.2e} "
              + ("(all within 1e-5)" if not bad else "; OUTSIDE 1e-5: " + ", ".join(f"#{i} {m} {e:.1e}"
                                                                                 for i, m, e in bad))]
    failed = [(r.index, m, why) for r in results for m, why in r.failed.items()]
    for i, m, why in failed:
        lines.append(f"#{i} {m} did not compile ({why[:110]}...); its totals count a's time")
    for m in [m for m in picks if m in AUTOTUNED]:
        count = collections.Counter(r.picked.get(m, "failed") for r in results)
        lines += ["", f"{m} ({METHODS[m]}): generated code " + ", ".join(f"{k} {v}" for k, v in count.items())
                  + f" of {len(results)} cases; autotune candidates, ms (Inductor's own benchmark):"]
        for r in results:
            cand = r.candidates(m)
            text = ", ".join(f"{k} {v:.4f}" for k, v in cand.items()) if cand else (
                "no autotuning (one choice only)" if m in r.picked else "-")
            lines.append(f"  #{r.index:<2} {r.picked.get(m, 'failed'):<6} {text}")
    tot, tot_ext = report["totals_ms_per_step"], report["totals_extern_ms_per_step"]
    prof = PROFILE_MS.get(info["actor"])
    lines += ["", "products per training step, ms (the sum of count x time; a's time where a method cannot do a case):",
              f"  {'':<8} {'':<42} {'all':>8} {'ext only':>9}"]
    for m, v in tot.items():
        lines.append(f"  {m:<8} {method_name(m):<42} {v:>8.3f} {tot_ext[m]:>9.3f}")
    if prof is not None:
        lines.append(f"  profile of the compiled update, 5 seeds (aoti_torch_cpu_bmm_out, 16.5 / 16.0 calls per step): "
                     f"{prof} ms; compare 'ext only'")
    return "\n".join(lines)


def keep_busy(cases: list[Case], stop: Any) -> None:
    """Run ``cases``' products eagerly (method a), one thread, until ``stop`` (an Event) is set."""
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(1)
    calls = [(op_call(c), make_inputs(c, generator)) for c in cases]
    while not stop.is_set():
        for fn, inputs in calls:
            fn(*inputs)


@contextlib.contextmanager
def busy_cores(count: int, cases: list[Case]) -> Iterator[None]:
    """``count`` processes running :func:`keep_busy` on ``cases`` for the duration of the block."""
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    procs = [ctx.Process(target=keep_busy, args=(cases, stop), daemon=True) for _ in range(count)]
    for proc in procs:
        proc.start()
    try:
        time.sleep(2.0 if count else 0.0)  # their start-up (imports, inputs) out of the timed window
        yield
    finally:
        stop.set()
        for proc in procs:
            proc.join(timeout=30)


def bound_line(report: dict[str, Any]) -> str:
    """The products' bound on a worker of the report's seeds (see the module's docstring)."""
    seeds = len(report["config"]["seeds"])
    ms = report["totals_extern_ms_per_step"].get("a")
    if not ms:
        return "bound: needs method a"
    busy = report["busy_cores"]
    return (f"bound: the products kept when compiled take {ms:.2f} ms a step (a), {busy} other core(s) busy: "
            f"a worker of {seeds} seed(s) reaches at most {seeds / ms * 1e3:.0f} seed-steps/s")


# ----- the command ---------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fp32_products.py", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Time the matrix products of a multi-seed TD3 update (the shapes and strides recorded from "
        "the eager update of the Trainer mdcsan bench builds) in fp32, one thread, each way: eager with the "
        "recorded strides (a), eager on contiguous inputs (b), a loop of torch.mm over the seeds (c), "
        "torch.compile default (d), torch.compile max_autotune with TorchInductor's C++ GEMM template against "
        "aten (e), torch.compile with cpp_wrapper (f), the C++ template alone (g); each compiled one also through "
        "its generated graph's call(), without Dynamo's and AOTAutograd's per-call cost.",
        epilog="Run:\n" + (__doc__ or "").split("\n\n", 1)[1].split("\n\n", 1)[0])
    p.add_argument("--actor", choices=("mdc-san", "dan"), default="mdc-san", help="actor network (default mdc-san)")
    p.add_argument("--env", default="Hopper-v5", metavar="ID", help="Gymnasium task (default Hopper-v5)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], metavar="S",
                   help="seeds trained together (default 0 1 2 3 4: one worker of a ten-seed run on 2 cores)")
    p.add_argument("--methods", nargs="+", choices=sorted(METHODS), default=list(DEFAULT_METHODS), metavar="M",
                   help="methods to time, a subset of " + ", ".join(f"{k} ({v})" for k, v in METHODS.items())
                   + f" (default {' '.join(DEFAULT_METHODS)})")
    p.add_argument("--min-time", type=float, default=0.2, metavar="S",
                   help="seconds of calls per measurement (default 0.2)")
    p.add_argument("--repeats", type=int, default=5, help="measurements per method and case, median (default 5)")
    p.add_argument("--cases", type=int, nargs="+", metavar="I",
                   help="time only these cases (indices in the printed list; default all)")
    p.add_argument("--warmup", type=int, default=300,
                   help="uniform random steps filling the replay (default 300; at least the batch size)")
    p.add_argument("--warmup-updates", type=int, default=2, help="updates before the recorded ones (default 2)")
    p.add_argument("--record-updates", type=int, default=2,
                   help="updates recorded (default 2; even: the actor updates every other step)")
    p.add_argument("--busy-cores", type=int, default=0, metavar="K",
                   help="keep K other cores busy with the same products meanwhile, as a run's other workers do "
                   "(default 0; 1 for a ten-seed run's two workers on 2 cores)")
    p.add_argument("--list", action="store_true", help="print the cases with their counts and stop")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON to OUT")
    p.add_argument("-v", "--verbose", action="store_true", help="say what is being done, on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.record_updates < 1 or args.record_updates % 2:
        raise SystemExit("--record-updates must be a positive even number (the actor updates every other step)")
    if args.min_time <= 0 or args.repeats < 1:
        raise SystemExit("--min-time must be positive and --repeats at least 1")
    torch.set_num_threads(1)
    methods = [m for m in METHODS if m in args.methods]
    t0 = time.perf_counter()
    counts, info = record_products(args.actor, args.env, args.seeds, args.warmup, args.warmup_updates,
                                   args.record_updates)
    if args.verbose:
        print(f"recorded {len(counts)} cases in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    chosen = list(enumerate(counts.items()))
    if args.list:
        print(f"{info['env']} {info['actor']} x{len(info['seeds'])} seeds: {len(chosen)} distinct products, "
              f"{sum(counts.values()):g} calls per training step (eager update)")
        print(f"{'#':>2} {'count':>5} {'lay':>3} {'ext':>3} {'MFLOP':>7}  case")
        for i, (case, n) in chosen:
            print(f"{i:>2} {n:>5g} {case.layout():>3} {'y' if case.extern_when_compiled() else 'n':>3} "
                  f"{case.flops() * 1e-6:>7.2f}  {case.label()}")
        return 0
    if args.cases:
        bad = [i for i in args.cases if not 0 <= i < len(chosen)]
        if bad:
            raise SystemExit(f"--cases {bad}: there are {len(chosen)} cases (0-{len(chosen) - 1})")
        chosen = [chosen[i] for i in args.cases]
    if args.busy_cores < 0:
        raise SystemExit("--busy-cores must be 0 or more")
    results = []
    with busy_cores(args.busy_cores, [c for c in counts if c.extern_when_compiled()]):
        for i, (case, count) in chosen:
            if args.verbose:
                print(f"case {i}: {case.label()} x{count:g}", file=sys.stderr)
            results.append(measure_case(case, count, i, methods, args.min_time, args.repeats, args.verbose))
    report: dict[str, Any] = {
        "config": info, "torch": torch.__version__, "cpu": cpu_model(), "threads": torch.get_num_threads(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "mkl": torch.backends.mkl.is_available(),
        "mkldnn": torch.backends.mkldnn.is_available(), "methods": {m: METHODS[m] for m in methods},
        "min_time": args.min_time, "repeats": args.repeats, "busy_cores": args.busy_cores,
        "all_cases": [{"index": i, "count_per_step": n, **c.to_json()} for i, (c, n) in enumerate(counts.items())],
        "results": [r.to_json() for r in results],
        "totals_ms_per_step": {}, "totals_extern_ms_per_step": {}, "profile_ms_per_step": PROFILE_MS.get(args.actor),
    }
    report["totals_ms_per_step"] = {k: round(v, 4) for k, v in totals(results, methods).items()}
    report["totals_extern_ms_per_step"] = {k: round(v, 4) for k, v in totals(results, methods, True).items()}
    if args.cases:
        report["note"] = "only the cases " + " ".join(map(str, args.cases)) + " were timed: the totals are theirs"
    report["bound"] = bound_line(report)
    print(format_report(report, results, methods))
    print(report["bound"])
    if args.cases:
        print(f"(totals over the timed cases {' '.join(map(str, args.cases))} only)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
