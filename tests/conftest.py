"""Shared fixtures: the thesis's printed numbers; waiting on observed events, not on the wall clock."""

from __future__ import annotations

import re
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from cagetrack.scenario import find_scenario

REPO = Path(__file__).resolve().parent.parent
SHARED_REFERENCE = REPO.parent / "shared" / "reference" / "aries_thesis.toml"
VENDORED_REFERENCE = Path(__file__).resolve().parent / "reference" / "aries_thesis.toml"


def reference_path() -> Path:
    """The project's shared reference file, else the copy kept beside the tests."""
    return SHARED_REFERENCE if SHARED_REFERENCE.is_file() else VENDORED_REFERENCE


@pytest.fixture(scope="session")
def thesis() -> dict[str, Any]:
    """The numbers the thesis prints (../shared/reference/aries_thesis.toml)."""
    return tomllib.loads(reference_path().read_text())


def decimals(value: float) -> int:
    """Number of decimals a printed reference number carries (e.g. -0.0361 -> 4)."""
    text = repr(float(value))
    return len(text.split(".")[1]) if "." in text and "e" not in text else 4


@pytest.fixture(scope="session")
def chromium() -> str:
    """Path of Debian's chromium, installed by tests/prereq.sh when absent (CI runs as root)."""
    import shutil
    import subprocess

    exe = shutil.which("chromium")
    if exe is None:
        res = subprocess.run(["bash", str(REPO / "tests" / "prereq.sh")], capture_output=True, text=True,
                             timeout=900)
        assert res.returncode == 0, f"tests/prereq.sh could not install chromium:\n{res.stderr[-2000:]}"
        exe = shutil.which("chromium")
    assert exe is not None, "chromium still missing after tests/prereq.sh"
    return exe


@pytest.fixture
def systems():
    """A list to register started Systems in; every child is stopped after the test."""
    started: list = []  # gcs.station.launch.System
    yield started
    for s in started:
        s.close(grace_s=3.0)


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.1) -> Any:
    """Poll ``predicate`` until it returns something truthy, and return that.

    ``timeout_s`` only guards against a hang (make it generous: the machine may be loaded); it
    never decides a verdict, so running out raises an AssertionError naming ``what`` was awaited.
    """
    end = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"waited {timeout_s:.0f} s (a guard against a hang) for: {what}")
        time.sleep(poll_s)


class TlogTail:
    """The whole records of a ``.tlog`` still being written, read as they reach the disk.

    A ground station's background flush may end on a partial record; that one is read on a
    later :meth:`poll`, once complete. Frames are decoded by pymavlink (``common``).
    """

    def __init__(self, path: Path) -> None:
        from pymavlink.dialects.v20 import common

        self.path = Path(path)
        self.records: list[tuple[float, Any]] = []  # (stamp s on the writer's clock, message), in file order
        self._mav = common.MAVLink(None)
        self._buf = b""
        self._offset = 0

    def poll(self) -> list[tuple[float, Any]]:
        """Read what reached the disk since the last call; all records so far."""
        from pymavlink.dialects.v20 import common

        if not self.path.exists():
            return self.records
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            new = fh.read()
        self._offset += len(new)
        buf = self._buf + new
        i = 0
        while len(buf) - i >= 8 + 3:
            magic, payload = buf[i + 8], buf[i + 9]
            if magic == common.PROTOCOL_MARKER_V2:
                signed = buf[i + 10] & common.MAVLINK_IFLAG_SIGNED
                n = common.HEADER_LEN_V2 + payload + 2 + (common.MAVLINK_SIGNATURE_BLOCK_LEN if signed else 0)
            elif magic == common.PROTOCOL_MARKER_V1:
                n = common.HEADER_LEN_V1 + payload + 2
            else:
                raise AssertionError(f"{self.path}: not a .tlog record at byte {self._offset - len(buf) + i}")
            if len(buf) - i < 8 + n:
                break
            stamp_s = int.from_bytes(buf[i:i + 8], "big") / 1e6
            self.records.append((stamp_s, self._mav.decode(bytearray(buf[i + 8:i + 8 + n]))))
            i += 8 + n
        self._buf = buf[i:]
        return self.records

    def of(self, kind: str, sysid: int | None = None) -> list[Any]:
        """Messages of type ``kind`` (from ``sysid``, if given) read so far, in file order."""
        return [m for _t, m in self.records if m.get_type() == kind and (sysid is None or m.get_srcSystem() == sysid)]

    def vehicle_time_s(self, sysid: int = 1) -> float:
        """The vehicle's own time (its newest ATTITUDE's time_boot_ms) on disk so far; -1 before any."""
        self.poll()
        att = self.of("ATTITUDE", sysid)
        return att[-1].time_boot_ms / 1e3 if att else -1.0

    def wait_vehicle_time(self, t_s: float, timeout_s: float, sysid: int = 1) -> float:
        """Wait (``timeout_s`` only guards a hang) until vehicle ``sysid``'s time in the log reaches ``t_s``."""
        reached = wait_until(lambda: [t for t in (self.vehicle_time_s(sysid),) if t >= t_s], timeout_s,
                             f"vehicle {sysid}'s time in {self.path.name} to reach {t_s:.3f} s")
        return reached[0]


def short_sea_trial(tmp_path: Path, seconds: float = 20.0) -> Path:
    """The sea-trial scenario cut to ``seconds`` (a copy in tmp_path)."""
    text = find_scenario("sea-trial").read_text()
    path = tmp_path / "sea-trial-short.toml"
    path.write_text(re.sub(r"(?m)^duration_s = .*$", f"duration_s = {seconds}", text))
    return path
