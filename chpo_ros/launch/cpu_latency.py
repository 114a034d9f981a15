"""Ask Linux to keep the CPUs out of deep idle states while a graph runs (PM QoS).

A lockstep loop sleeps between messages for a fraction of a millisecond at a time. On
these machines the idle CPU halts (the ``haltpoll`` cpuidle driver with no polling), and
the work that follows a halt costs two to three times its warm cost (``benchmarks/
bench_cold_work.py``). Writing a maximum wake-up latency to ``/dev/cpu_dma_latency`` and
holding the file open is the kernel's documented way to forbid the idle states slower than
that ("PM QoS", Documentation/power/pm_qos_interface.rst); ``0`` keeps idle CPUs polling.
The request ends when the file is closed (also when the process dies), so it never
outlives the graph. It costs power: the CPUs spin instead of sleeping. Real-time robotics
setups do the same (``cyclictest`` holds it by default).

Writing needs root (or write access to the device); :class:`CpuLatencyRequest` raises
``OSError`` naming the device and the value otherwise.
"""

from __future__ import annotations

import contextlib
import os
import struct
from contextlib import AbstractContextManager
from types import TracebackType

DEVICE = "/dev/cpu_dma_latency"


class CpuLatencyRequest:
    """``with CpuLatencyRequest(0): ...`` holds a maximum CPU wake-up latency (microseconds)."""

    def __init__(self, max_latency_us: int, device: str = DEVICE):
        if not 0 <= max_latency_us <= 2**31 - 1:
            raise ValueError(f"cpu latency must be in [0, 2^31 - 1] us, got {max_latency_us}")
        self.max_latency_us = int(max_latency_us)
        self.device = device
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> CpuLatencyRequest:
        try:
            fd = os.open(self.device, os.O_WRONLY)
        except OSError as err:
            raise OSError(err.errno, f"cannot request a CPU latency of {self.max_latency_us} us:"
                          f" {self.device}: {err.strerror} (needs root or write access)"
                          ) from None
        try:
            os.write(fd, struct.pack("=i", self.max_latency_us))  # the device takes an s32
        except OSError as err:
            os.close(fd)
            raise OSError(err.errno, f"cannot request a CPU latency of {self.max_latency_us} us:"
                          f" writing {self.device}: {err.strerror}") from None
        self._fd = fd
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        if self._fd is not None:
            os.close(self._fd)  # the kernel drops the request with the last open file
            self._fd = None


def hold_cpu_latency(max_latency_us: int | None) -> AbstractContextManager[object]:
    """A :class:`CpuLatencyRequest` for ``max_latency_us``, or nothing for ``None``."""
    if max_latency_us is None:
        return contextlib.nullcontext()
    return CpuLatencyRequest(max_latency_us)
