"""The session log's file as foxglove-sdk's MCAP writer sees it (write, seek, flush):
a write error is kept, not raised in the SDK's code, for the recorder to raise.

The writer asks for its position (``seek(0, SEEK_CUR)``) about 15 times a chunk, and
seeks back once a chunk to fill in the chunk's length. :class:`LogFile` keeps the
position itself and seeks the file only to move it (2 300 of the 2 600 seeks of a
5 s session are questions). The recorder opens the file unbuffered: a buffered
file's seek wrote out its buffer at every question, which is what put the open
chunk's header on disk for a killed session to leave; unbuffered, every write of the
SDK reaches the OS at once, so a kill leaves on disk everything the writer wrote."""

from __future__ import annotations

from pathlib import Path
from typing import IO

from exo_hil.errors import LogFileError


class LogFile:
    """The log's file, as foxglove-sdk's writer sees it (write, seek, flush).

    The first failed write (disk full, file too large, I/O error) is kept in
    :attr:`error` and every write after it is dropped: the SDK's writer calls this
    from its own code, so the recorder raises the error (one :class:`LogFileError`)
    at its next call, and the session can still stop the drives safely; the file
    keeps what was complete before."""

    def __init__(self, f: IO[bytes], path: Path) -> None:
        self._f = f
        self._path = path
        self.error: OSError | None = None
        self.reported = False
        #: the position the writer is at (after a failure: believes it is at); the
        #: file is opened new, at 0
        self._pos = 0
        #: the end of what was written (``SEEK_END``'s base)
        self._end = 0

    def failure(self) -> LogFileError:
        """The error to raise for :attr:`error`."""
        err = self.error
        reason = (err.strerror or err) if err is not None else "unknown error"
        return LogFileError(
            f"{self._path}: cannot write the session log ({reason}): it ends"
            " at its last complete chunk"
        )

    def _failed(self, err: OSError) -> None:
        self.error = err

    def write(self, data: bytes | bytearray | memoryview) -> int:
        n = len(data)
        if self.error is None:
            try:
                n = self._f.write(data)
            except OSError as err:
                self._failed(err)
                n = len(data)  # dropped: the writer goes on as if it were written
        self._pos += n
        if self._pos > self._end:
            self._end = self._pos
        return n

    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == 0:
            target = offset
        elif whence == 1:
            target = self._pos + offset
        elif whence == 2:
            target = self._end + offset
        else:
            raise ValueError(f"seek: expected whence 0, 1 or 2, got {whence}")
        if target < 0:
            raise ValueError(f"seek: expected a position of 0 or more, got {target}")
        if target != self._pos and self.error is None:
            try:
                self._f.seek(target)
            except OSError as err:
                self._failed(err)
        self._pos = target
        return target

    def flush(self) -> None:
        if self.error is not None:
            return
        try:
            self._f.flush()
        except OSError as err:
            self._failed(err)

    def close(self) -> None:
        try:
            self._f.close()
        except OSError as err:  # the buffered tail could not be written
            if self.error is None:
                self.error = err
