"""What this machine offers a training run: its CPU cores and whether its CPU has bf16 matrix units.

Read from the operating system (``os.sched_getaffinity``, ``/proc/cpuinfo``), so that the speed
settings left to the machine (:func:`mdcsan.config.machine_settings`) are chosen without timing
anything. Elsewhere than Linux the answers are the cautious ones: ``os.cpu_count`` cores, no bf16
matrix units.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

#: ``/proc/cpuinfo`` flags of bf16 matrix units, per machine architecture: Intel's AMX-BF16 tiles,
#: and Arm's BF16 matrix-multiply instructions (BFMMLA).
BF16_MATRIX_FLAGS = {"x86_64": ("amx_bf16",), "aarch64": ("bf16",)}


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


def bf16_matrix_unit(flags: set[str] | None = None, arch: str | None = None) -> str | None:
    """The flag naming this CPU's bf16 matrix units (``amx_bf16``, ``bf16``), or None without
    them. ``flags`` and ``arch`` default to this machine's."""
    flags = cpu_flags() if flags is None else flags
    arch = platform.machine() if arch is None else arch
    return next((f for f in BF16_MATRIX_FLAGS.get(arch, ()) if f in flags), None)
