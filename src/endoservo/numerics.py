"""Pinned CPU kernels, and a fingerprint of the numerics a run used.

torch chooses its CPU kernels when it runs, from the instruction sets the CPU has:

* ATen's vectorised element-wise and reduction kernels (``ATEN_CPU_CAPABILITY``);
* oneDNN's convolutions (``ONEDNN_MAX_CPU_ISA``);
* MKL's BLAS, for the fully connected layers (``MKL_CBWR``).

Kernels of different vector widths sum in different orders. So the same seeded training
run gives weights that differ in their last bits between, say, an AVX2 and an AVX-512
machine. The closed loop then magnifies the difference. This is the likely reason why one
commit gave Table II vision cells up to 1.6 deg apart on two machines, while every cell
without vision agreed to the last digit.

What was measured on this project's 2-core AVX2 target (AMD EPYC):

* A short seeded training run of the default preset's net gave other weights with
  ``ATEN_CPU_CAPABILITY=default``, with ``ONEDNN_MAX_CPU_ISA=SSE41`` and with
  ``MKL_CBWR=COMPATIBLE`` than with the libraries' own choice.
* Mesa llvmpipe's ``LP_NATIVE_VECTOR_WIDTH=128`` changed neither of the two frames
  compared (one endoscope frame, one CAD render).
* Every ``MKL_CBWR`` branch tried (``AUTO``, ``AVX2``, ``AVX512``, ``COMPATIBLE`` and
  others) changed the default model's estimates, by about 1e-6 deg. With ``AVX2`` that
  alone moved Table II vision cells by up to 2 deg. Presumably a tiny difference flips a
  discrete outcome (a mask pixel, a nearest render, the moment the friction lets go),
  and the loop carries it on.

:func:`pin_cpu_kernels` therefore caps ATen and oneDNN at AVX2 (:data:`PINNED_KERNELS`).
It runs when :mod:`endoservo` is imported, and it sets only variables the user has not
set. On an AVX2 CPU the pins are what the libraries choose anyway: with and without them
the short training run gave the same weights, and the default model gave the same
Table II and Fig. 7 to the last digit. On an AVX-512 CPU they should give the AVX2
machine's kernels; this is untested, since no AVX-512 machine was at hand. The pins are
set only on x86-64 Linux CPUs that report ``avx2`` and ``fma``:
torch does not check ``ATEN_CPU_CAPABILITY`` against the hardware, and a CPU without
AVX2 would stop on an illegal instruction.

MKL is not pinned. Intel documents ``MKL_CBWR=AVX2`` as reproducible only on Intel CPUs
(others run MKL's automatic branch). ``MKL_CBWR=COMPATIBLE`` is the branch meant to
agree across vendors, but here it changed the trained weights and the estimates, and
made each network's embedding about 0.8 ms slower (``endoservo bench pose``). A user who
needs two vendors' machines to agree can set it on both.

The pins act only if they are set before torch runs its first operation. A script that
computes with torch before it imports endoservo runs unpinned. So
:func:`numerics_fingerprint` reports the kernels that torch actually uses, and ``endoservo
run`` writes it into ``results.json``.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any

__all__ = [
    "KERNEL_VARIABLES",
    "PINNED_KERNELS",
    "cpu_flags",
    "numerics_fingerprint",
    "pin_cpu_kernels",
]

#: The environment variables that cap torch's CPU kernels, and the value each is set to.
PINNED_KERNELS: dict[str, str] = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}
#: The variables the fingerprint reports: the pins, and MKL's branch (see above).
KERNEL_VARIABLES: tuple[str, ...] = (*PINNED_KERNELS, "MKL_CBWR")
#: CPU flags that every pinned kernel needs.
_REQUIRED_FLAGS = frozenset({"avx2", "fma"})
_X86_64 = frozenset({"x86_64", "amd64"})
_CPUINFO = Path("/proc/cpuinfo")


def _cpuinfo_field(name: str, cpuinfo: Path = _CPUINFO) -> str | None:
    """The first ``name : value`` line of ``cpuinfo``, or None if there is none."""
    try:
        text = cpuinfo.read_text(errors="replace")
    except OSError:
        return None
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == name:
            return value.strip()
    return None


def cpu_flags(cpuinfo: Path = _CPUINFO) -> frozenset[str]:
    """The CPU's feature flags from ``/proc/cpuinfo``; empty where it cannot be read."""
    flags = _cpuinfo_field("flags", cpuinfo)
    return frozenset(flags.split()) if flags else frozenset()


def pin_cpu_kernels(
    environ: MutableMapping[str, str] | None = None,
    *,
    flags: frozenset[str] | None = None,
    machine: str | None = None,
    system: str | None = None,
) -> dict[str, str]:
    """Cap ATen's and oneDNN's CPU kernels at AVX2 (:data:`PINNED_KERNELS`), where the CPU
    has it.

    Parameters
    ----------
    environ
        The environment to set; None means ``os.environ``.
    flags, machine, system
        The CPU's flags, ``platform.machine()`` and ``platform.system()``; None reads
        this machine's.

    Returns
    -------
    dict[str, str]
        The variables this call set (those the user had set are left alone). Empty on
        a CPU that is not x86-64 or lacks AVX2 or FMA, and on systems other than Linux.
    """
    env = os.environ if environ is None else environ
    machine = platform.machine() if machine is None else machine
    system = platform.system() if system is None else system
    if system != "Linux" or machine.lower() not in _X86_64:
        return {}
    flags = cpu_flags() if flags is None else flags
    if not _REQUIRED_FLAGS <= flags:
        return {}
    set_now = {}
    for name, value in PINNED_KERNELS.items():
        if name not in env:
            env[name] = value
            set_now[name] = value
    return set_now


def numerics_fingerprint() -> dict[str, Any]:
    """What decides this process's floating-point results, for ``results.json``.

    Returns
    -------
    dict
        ``machine``, ``cpu`` (the model name, or null), ``avx512`` (whether the CPU
        reports AVX-512F), ``python``, ``torch``, ``torch_cpu_capability`` (the ATen
        kernels in use), and ``ATEN_CPU_CAPABILITY``, ``ONEDNN_MAX_CPU_ISA`` and
        ``MKL_CBWR`` as this process sees them (null where unset).
    """
    import torch

    return {
        "machine": platform.machine(),
        "cpu": _cpuinfo_field("model name"),
        "avx512": "avx512f" in cpu_flags(),
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        **{name: os.environ.get(name) for name in KERNEL_VARIABLES},
    }
