"""What machine a measurement ran on: the CPU model name and the vector instruction set torch uses
(learned trials differ across CPU types: oneDNN picks its kernels, and so its rounding, by the
instruction set, so two CPUs that share a name can still differ)."""

from __future__ import annotations

import platform
from functools import lru_cache


@lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (Linux), else ``platform.processor()``."""
    return _cpuinfo_field("model name") or platform.processor() or "unknown"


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
    flags = _cpuinfo_field("flags")
    return None if flags is None else bf16_in_flags(flags.split())


def bf16_in_flags(flags: list[str]) -> bool:
    """True if a ``/proc/cpuinfo`` flag list names a bfloat16 unit (AVX-512 BF16 or AMX-BF16)."""
    return "avx512_bf16" in flags or "amx_bf16" in flags


def _cpuinfo_field(name: str) -> str | None:
    """The value of the first ``name : value`` line of ``/proc/cpuinfo``; ``None`` if the file
    cannot be read or has no such line."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(name):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None
