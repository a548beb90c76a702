"""What this machine offers a training run: its CPU cores, and whether its CPU computes bf16
products fast enough for bf16-mixed to pay.

The cores and the CPU's bf16 instructions are read from the operating system and from torch
(``os.sched_getaffinity``, torch's own reading of the CPU, ``/proc/cpuinfo``); whether those
instructions are fast is measured, in a fraction of a second, on the update's own product shapes
(:func:`bf16_speed`). The speed settings left to the machine (:func:`mdcsan.config.machine_settings`)
follow from these answers. Elsewhere than Linux the answers are the cautious ones: ``os.cpu_count``
cores, and bf16 only where torch reports it.
"""

from __future__ import annotations

import functools
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import torch

#: CPU flags of bf16 arithmetic, per machine architecture, in the order they are named: Intel's
#: AMX-BF16 matrix tiles; AVX-512 BF16 dot products (VDPBF16PS: AMD Zen 4 and Zen 5, Intel Cooper
#: Lake and later Xeons), on which oneDNN runs bf16 products with fp32 accumulation as on AMX; and
#: Arm's BF16 matrix-multiply and dot-product instructions (BFMMLA, BFDOT).
BF16_FLAGS = {"x86_64": ("amx_bf16", "avx512_bf16"), "aarch64": ("bf16",)}
#: The products :func:`bf16_speed` times, ``(rows, inner, columns)``: a five-seed update's
#: minibatch of 100 over 5 timesteps through the actor's hidden layer, an input population of 110
#: neurons (Hopper's 11 observations x 10) and an output population (3 actions x 10).
BF16_PROBE_SHAPES = ((500, 256, 256), (500, 110, 256), (500, 256, 30))
#: bf16-mixed is chosen only where the CPU's bf16 products run at least this many times as fast as
#: its fp32 ones: the casts and the fp32 elementwise work around the products take the rest of the
#: step. On a 2-core AMD EPYC (AVX-512 BF16, no AMX) the products ran 3.5-4x as fast in bf16 and
#: the whole mdc-san step 2.2x (benchmarks/results/bf16/).
MIN_BF16_SPEEDUP = 2.0


@dataclass(frozen=True)
class Bf16Speed:
    """A CPU's bf16 arithmetic: the flag that names it and how many times as fast as fp32 its
    products ran on :data:`BF16_PROBE_SHAPES`, one thread."""

    flag: str
    speedup: float

    @property
    def pays(self) -> bool:
        """Whether bf16-mixed is worth choosing: at least :data:`MIN_BF16_SPEEDUP`."""
        return self.speedup >= MIN_BF16_SPEEDUP


def cpu_cores() -> int:
    """The CPU cores this process may use: those it may run on (its affinity mask where the OS
    has one), or fewer where ``OMP_NUM_THREADS`` says so (a scheduler's share: Ray sets it to a
    task's CPUs; a script running several trainings side by side sets it to 1)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    share = os.environ.get("OMP_NUM_THREADS", "")
    if share.isdigit() and int(share) > 0:
        cores = min(cores, int(share))
    return max(1, cores)


def _cpuinfo_field(names: tuple[str, ...], cpuinfo: Path) -> str | None:
    """The value of the first of ``names`` in ``cpuinfo``, None where there is no such line or file."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in names:
            return value.strip()
    return None


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The feature flags of the first processor in ``cpuinfo`` (``flags`` on x86, ``Features``
    on Arm); empty where there is no such file."""
    return set((_cpuinfo_field(("flags", "Features"), cpuinfo) or "").split())


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The processor's name (``model name`` in ``cpuinfo``), else what Python's platform says."""
    return _cpuinfo_field(("model name",), cpuinfo) or platform.processor() or platform.machine()


def torch_cpu_flags() -> set[str] | None:
    """The CPU features torch itself reads (its cpuinfo library), as the names of ``/proc/cpuinfo``
    (``amx_bf16``, ``avx512_bf16``); None where this torch build does not report them."""
    capability = getattr(getattr(torch._C, "_cpu", None), "_get_cpu_capability", None)
    if capability is None:
        return None
    return {name for name, value in capability().items() if value is True}


def onednn_bf16() -> bool:
    """Whether torch's oneDNN runs bf16 products on this CPU at all (emulated or not)."""
    check = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    return bool(torch.backends.mkldnn.is_available() and check is not None and check())


def bf16_hardware(flags: set[str] | None = None, arch: str | None = None) -> str | None:
    """The flag naming this CPU's bf16 arithmetic (:data:`BF16_FLAGS`: ``amx_bf16``,
    ``avx512_bf16``, ``bf16``), or None without it. ``flags`` default to what torch reports of this
    CPU where it can, else to ``/proc/cpuinfo``'s (an empty set where torch's oneDNN has no bf16
    products here); ``arch`` to this machine's."""
    if flags is None:
        flags = (torch_cpu_flags() or cpu_flags()) if onednn_bf16() else set()
    arch = platform.machine() if arch is None else arch
    return next((f for f in BF16_FLAGS.get(arch, ()) if f in flags), None)


def product_seconds(dtype: torch.dtype, repeats: int = 10) -> float:
    """The fastest of ``repeats`` passes over :data:`BF16_PROBE_SHAPES`' products in ``dtype``, in
    seconds, on torch's current threads."""
    gen = torch.Generator().manual_seed(0)
    pairs = [(torch.randn(m, k, generator=gen).to(dtype), torch.randn(k, n, generator=gen).to(dtype))
             for m, k, n in BF16_PROBE_SHAPES]
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for a, b in pairs:
            torch.mm(a, b)
        best = min(best, time.perf_counter() - start)
    return best


@functools.cache
def bf16_speed() -> Bf16Speed | None:
    """This CPU's bf16 arithmetic and its speed, measured once per process on one thread (fp32 and
    bf16 in turn, three rounds, the fastest pass of each); None without bf16 hardware
    (:func:`bf16_hardware`)."""
    flag = bf16_hardware()
    if flag is None:
        return None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        fp32, bf16 = float("inf"), float("inf")
        for _ in range(3):
            fp32 = min(fp32, product_seconds(torch.float32))
            bf16 = min(bf16, product_seconds(torch.bfloat16))
    finally:
        torch.set_num_threads(threads)
    return Bf16Speed(flag, fp32 / bf16)
