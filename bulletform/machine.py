"""What machine a measurement ran on: the CPU model name and the vector instruction set torch uses
(learned trials differ across CPU types: oneDNN picks its kernels, and so its rounding, by the
instruction set, so two CPUs that share a name can still differ)."""

from __future__ import annotations

import platform
from functools import lru_cache


@lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (Linux), else ``platform.processor()``."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


@lru_cache(maxsize=1)
def cpu_isa() -> str:
    """The vector instruction set torch dispatches its CPU kernels to (``"AVX2"``, ``"AVX512"``,
    ...: ``torch.backends.cpu.get_cpu_capability()``), or ``"unknown"``."""
    try:
        import torch

        return str(torch.backends.cpu.get_cpu_capability())
    except (ImportError, AttributeError, RuntimeError):
        return "unknown"
