"""The machine a benchmark ran on, for the line every benchmark prints with its figures."""

from __future__ import annotations

import os
import platform

import torch

FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16")
"""The CPU flags that decide the speed of torch's kernels here."""


def cpu() -> str:
    """`model name (flags)` from /proc/cpuinfo, e.g. `AMD EPYC (avx2)`."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:
        pass
    return f"{model} ({' '.join(f for f in FLAGS if f in flags) or 'none of ' + '/'.join(FLAGS)})"


def describe() -> str:
    """One line: host, CPU model and flags, cores, torch's threads and CPU capability."""
    return (
        f"machine: {platform.node()}, {cpu()}, {os.cpu_count()} cores, torch "
        f"{torch.__version__} on {torch.get_num_threads()} threads "
        f"(capability {torch.backends.cpu.get_cpu_capability()})"
    )
