"""The ``.tlog`` recorder: every MAVLink frame in and out, in the format that pymavlink's
``mavlogdump.py``, MAVExplorer and QGroundControl read: an 8-byte big-endian timestamp in
microseconds since the Unix epoch, then the raw frame."""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


_TLOG_STAMP = struct.Struct(">Q")


def _unix_time_us() -> int:
    """Microseconds since the Unix epoch (the tlog's timestamp)."""
    return time.time_ns() // 1000


class TlogWriter:
    """Append MAVLink frames to a ``.tlog`` file (timestamp, then the frame)."""

    def __init__(self, path: Path, *, clock_us: Callable[[], int] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: BinaryIO | None = open(path, "ab")  # buffered: one system call per 8 KiB
        self._clock_us = clock_us or _unix_time_us

    def write(self, frame: bytes | bytearray) -> None:
        if self._file is not None:
            self._file.write(_TLOG_STAMP.pack(self._clock_us()))
            self._file.write(frame)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
