"""The CPU wake-up latency request (chpo_ros.launch.cpu_latency) and chpo-launch's --cpu-latency-us,
against a plain file standing in for /dev/cpu_dma_latency."""

from __future__ import annotations

import functools
import struct

import pytest

from chpo_ros.launch import launcher as launch
from chpo_ros.launch.cpu_latency import CpuLatencyRequest


def test_request_writes_an_s32_and_holds_it_until_exit(tmp_path) -> None:
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    request = CpuLatencyRequest(7, device=str(device))
    assert not request.held
    with request as held:
        assert held.held
        assert struct.unpack("=i", device.read_bytes()) == (7,)
    assert not request.held


def test_bad_values_and_devices_are_named(tmp_path) -> None:
    with pytest.raises(ValueError, match="got -1"):
        CpuLatencyRequest(-1)
    missing = tmp_path / "no_such_device"
    with pytest.raises(OSError, match=f"latency of 0 us: {missing}"), \
            CpuLatencyRequest(0, device=str(missing)):
        pass


def test_launch_refuses_to_run_without_the_request(tmp_path, monkeypatch, capsys) -> None:
    missing = tmp_path / "no_such_device"
    monkeypatch.setattr(launch, "hold_cpu_latency",
                        functools.partial(CpuLatencyRequest, device=str(missing)))
    assert launch.main(["--sim", "moving", "--cpu-latency-us", "0"]) == 1
    out = capsys.readouterr().out
    assert f"error: --cpu-latency-us 0: [Errno 2] cannot request a CPU latency of 0 us: {missing}" \
        in out
    assert "started" not in out
