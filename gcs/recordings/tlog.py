"""Telemetry logs (``.tlog``): every MAVLink frame the ground station sends or receives.

Format (MAVProxy's, read by pymavlink's ``mavlogdump.py`` and MAVExplorer): each record is
an 8-byte big-endian timestamp in microseconds since the Unix epoch followed by the raw
MAVLink frame. Records are written whole under a lock, so frames from several link threads
never interleave. Reading a log back is :func:`cagetrack.recording.read_frames` (re-exported
here as ``read_tlog``) and :func:`cagetrack.recording.read_tlogs`.

Writes go in blocks: records gather in memory (one ``bytearray``) and reach the file in one
``write`` when the block fills (``BLOCK_BYTES``) or at the flush deadline. Durability: a
background thread moves the block to the OS (and fsyncs it, outside the lock, so the link
threads never wait for the disk) every ``flush_s / 2`` (0.25 s by default), so a crash or
SIGKILL loses at most the last half second (``tests/gcs/recordings/test_record.py`` kills a
recording ground station and checks it). A new writer always
opens a new file (exclusive create, a numbered suffix when the name is taken), so a ground
station restarted mid-mission never overwrites what was recorded before.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path

from cagetrack.errors import CagetrackError
from cagetrack.recording import read_frames as read_tlog  # the one reader; re-exported

FLUSH_S = 0.5
#: Records are written to the file in blocks of about this size (bytes), or sooner at the flush deadline.
BLOCK_BYTES = 1 << 16
_STAMP = struct.Struct(">Q")  # a record's 8-byte big-endian microseconds


def new_tlog_path(directory: Path, prefix: str = "gcs", suffix: str = ".tlog") -> Path:
    """A name for a new log in ``directory``: ``<prefix>-YYYYmmdd-HHMMSS[-N].tlog`` (not yet taken)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    return numbered(Path(directory) / f"{prefix}-{stamp}{suffix}")


def numbered(path: Path) -> Path:
    """``path`` if it is free, else the first free ``<stem>-N<suffix>`` beside it."""
    path = Path(path)
    n = 1
    p = path
    while p.exists() or p.with_suffix(".rrd").exists() and p.suffix == ".tlog":
        p = path.with_name(f"{path.stem}-{n}{path.suffix}")
        n += 1
    return p


class TlogWriter:
    """Append-only ``.tlog`` writer, safe to share between link threads.

    Parameters
    ----------
    path : Path, optional
        Exact file to create (refused if it exists). Otherwise a new name in ``directory``.
    directory : Path
        Where new logs go when ``path`` is not given.
    if_exists : {"refuse", "number"}
        When ``path`` exists: refuse (CagetrackError), or write ``<stem>-N.tlog`` beside it.
    prefix : str
        File-name prefix of new logs.
    flush_s : float
        Longest time a written record stays in the process before reaching the OS.

    Attributes
    ----------
    records : int
        Records written so far.
    """

    def __init__(self, path: Path | None = None, directory: Path = Path("runs"), prefix: str = "gcs",
                 flush_s: float = FLUSH_S, if_exists: str = "refuse") -> None:
        if not (0.0 < flush_s <= 60.0):
            raise CagetrackError(f"tlog flush interval {flush_s!r} s is outside (0, 60] s")
        if path is not None and if_exists == "number":
            path = numbered(Path(path))  # a restarted ground station: the next free name, never overwrite
        explicit = path is not None
        if path is None:
            Path(directory).mkdir(parents=True, exist_ok=True)
            path = new_tlog_path(Path(directory), prefix)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            try:
                self._fh = open(self.path, "xb")  # exclusive create: never overwrite a recording
                break
            except FileExistsError:
                if explicit:
                    raise CagetrackError(f"{self.path} exists; telemetry logs are never overwritten: "
                                         "choose another name, or give a directory (--out-dir)") from None
                self.path = new_tlog_path(self.path.parent, prefix)  # lost a race: take the next name
        self.flush_s = flush_s
        self.records = 0
        self._block = bytearray()
        self._lock = threading.Lock()
        self._dirty = False
        self._closed = False
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="tlog-flush", daemon=True)
        self._flusher.start()

    # one whole record per write(); cagetrack.link.Link.tlog calls write_frame
    def write(self, record: bytes) -> None:
        """Append one whole record (timestamp + frame); the background thread flushes it."""
        self._append(record)

    def write_frame(self, frame: bytes | bytearray, t_us: int | None = None) -> None:
        """Append a raw MAVLink frame stamped ``t_us`` (now if omitted)."""
        t = int(time.time() * 1e6) if t_us is None else int(t_us)
        self._append(_STAMP.pack(t), frame)

    def _append(self, *parts: bytes | bytearray) -> None:
        """One record (its parts joined) to the block; the block to the file when it is full."""
        with self._lock:
            if self._closed:
                return
            for part in parts:
                self._block += part
            self.records += 1
            self._dirty = True
            if len(self._block) >= BLOCK_BYTES:
                self._write_block()

    def _write_block(self) -> None:
        """The gathered records to the file, in one write (the lock held: records stay whole)."""
        if self._block:
            self._fh.write(self._block)
            self._block = bytearray()

    def flush(self) -> None:
        """Push everything written so far to the OS, then to disk."""
        with self._lock:
            if self._closed:
                return
            self._write_block()
            self._fh.flush()
            self._dirty = False
            fd = self._fh.fileno()
        # fsync outside the lock: the link threads writing frames never wait for the disk
        try:
            os.fsync(fd)
        except OSError:
            pass  # closed meanwhile: close() synced

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_s / 2):
            if self._dirty:
                self.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            self._write_block()
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._closed = True

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["BLOCK_BYTES", "FLUSH_S", "TlogWriter", "new_tlog_path", "numbered", "read_tlog"]
