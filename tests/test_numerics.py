"""The pinned CPU kernels (endoservo.numerics): when they are set, and what torch uses."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from endoservo.numerics import (
    KERNEL_VARIABLES,
    PINNED_KERNELS,
    cpu_flags,
    numerics_fingerprint,
    pin_cpu_kernels,
)

AVX2 = frozenset({"sse4_2", "avx", "avx2", "fma"})


def test_pins_aten_and_onednn_on_an_avx2_linux_cpu() -> None:
    env: dict[str, str] = {}
    set_now = pin_cpu_kernels(env, flags=AVX2, machine="x86_64", system="Linux")
    assert env == set_now == {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
    # an AVX-512 CPU is capped at AVX2 too: that is the point
    env = {}
    pin_cpu_kernels(env, flags=AVX2 | {"avx512f"}, machine="x86_64", system="Linux")
    assert env == PINNED_KERNELS


def test_a_users_setting_is_left_alone() -> None:
    env = {"ATEN_CPU_CAPABILITY": "avx512", "MKL_CBWR": "COMPATIBLE"}
    set_now = pin_cpu_kernels(env, flags=AVX2, machine="x86_64", system="Linux")
    assert set_now == {"ONEDNN_MAX_CPU_ISA": "AVX2"}
    assert env == {
        "ATEN_CPU_CAPABILITY": "avx512",
        "MKL_CBWR": "COMPATIBLE",  # MKL is never pinned
        "ONEDNN_MAX_CPU_ISA": "AVX2",
    }


@pytest.mark.parametrize(
    ("flags", "machine", "system"),
    [
        (AVX2 - {"avx2"}, "x86_64", "Linux"),  # torch would stop on an illegal instruction
        (AVX2 - {"fma"}, "x86_64", "Linux"),
        (frozenset(), "x86_64", "Linux"),  # /proc/cpuinfo unreadable
        (AVX2, "aarch64", "Linux"),
        (AVX2, "x86_64", "Darwin"),
    ],
)
def test_no_pin_where_the_cpu_cannot_run_it(
    flags: frozenset[str], machine: str, system: str
) -> None:
    env: dict[str, str] = {}
    assert pin_cpu_kernels(env, flags=flags, machine=machine, system=system) == {}
    assert env == {}


def test_cpu_flags_reads_the_first_flags_line(tmp_path: Path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: fpu sse2 avx2 fma\n\n"
        "processor\t: 1\nflags\t\t: fpu\n"
    )
    assert cpu_flags(info) == {"fpu", "sse2", "avx2", "fma"}
    assert cpu_flags(tmp_path / "missing") == frozenset()


def _capability(env: dict[str, str]) -> str:
    code = "import endoservo, torch; print(torch.backends.cpu.get_cpu_capability())"
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return done.stdout.strip()


@pytest.mark.skipif(not {"avx2", "fma"} <= cpu_flags(), reason="the CPU has no AVX2 and FMA")
def test_importing_endoservo_caps_torch_at_avx2_unless_the_user_says_otherwise() -> None:
    env = {k: v for k, v in os.environ.items() if k not in PINNED_KERNELS}
    assert _capability(env) == "AVX2"
    assert _capability({**env, "ATEN_CPU_CAPABILITY": "default"}) == "DEFAULT"


def test_the_fingerprint_reports_the_kernels_torch_uses() -> None:
    import torch

    fp = numerics_fingerprint()
    assert fp["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert fp["torch"] == torch.__version__
    want = {k: os.environ.get(k) for k in KERNEL_VARIABLES}
    assert {k: fp[k] for k in KERNEL_VARIABLES} == want
    assert isinstance(fp["avx512"], bool)


def _kernels_here(context: None, i: int, *, emit: object) -> dict[str, object]:
    """This process's pid, ATen kernels and pin variables (a run_tasks task)."""
    import torch

    return {
        "pid": os.getpid(),
        "capability": torch.backends.cpu.get_cpu_capability(),
        **{k: os.environ.get(k) for k in PINNED_KERNELS},
    }


def test_spawned_workers_run_the_kernels_of_the_parent() -> None:
    """The Table II trials and the training run in spawned workers: they must be pinned
    exactly as the process that started them."""
    import torch

    from endoservo.parallel import run_tasks

    got: dict[int, dict[str, object]] = {}
    run_tasks(_kernels_here, [(0,), (1,)], context=None, jobs=2, on_done=got.__setitem__)
    assert len(got) == 2 and os.getpid() not in {g["pid"] for g in got.values()}
    parent = {
        "capability": torch.backends.cpu.get_cpu_capability(),
        **{k: os.environ.get(k) for k in PINNED_KERNELS},
    }
    for g in got.values():
        assert {k: v for k, v in g.items() if k != "pid"} == parent
