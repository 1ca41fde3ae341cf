"""The machine a benchmark ran on, for the line every benchmark prints with its figures."""

from __future__ import annotations

import argparse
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


def describe(device: str = "cpu") -> str:
    """One line: host, CPU model and flags, cores, torch's threads and CPU capability, and the
    GPU when `device` is one."""
    line = (
        f"machine: {platform.node()}, {cpu()}, {os.cpu_count()} cores, torch "
        f"{torch.__version__} on {torch.get_num_threads()} threads "
        f"(capability {torch.backends.cpu.get_cpu_capability()})"
    )
    if torch.device(device).type == "cuda":
        line += f"; device {device}: {torch.cuda.get_device_name(torch.device(device))}"
    return line


def add_device_option(parser: argparse.ArgumentParser) -> None:
    """`--device` of a benchmark: where the models compute (`twin.device`; default cpu)."""
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto (twin.device)")
