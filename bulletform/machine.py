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


@lru_cache(maxsize=1)
def cpu_has_bf16() -> bool | None:
    """Whether the CPU does bfloat16 arithmetic (the ``avx512_bf16`` or ``amx_bf16`` flag of
    ``/proc/cpuinfo``); ``None`` where the flags cannot be read. Without it torch emulates bf16
    autocast, which on this project's AVX2 machine made the CNN about 15x slower than fp32."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return bf16_in_flags(line.split(":", 1)[1].split())
    except OSError:
        pass
    return None


def bf16_in_flags(flags: list[str]) -> bool:
    """True if a ``/proc/cpuinfo`` flag list names a bfloat16 unit (AVX-512 BF16 or AMX-BF16)."""
    return "avx512_bf16" in flags or "amx_bf16" in flags
