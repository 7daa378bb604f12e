"""An exclusive lock on one cache entry while it is built, shared by the caches of :mod:`geo_transfer.data`.

Runs of a sweep start together and need the same caches (the val and test correspondences and images of every
job of a grid are the same). A run that needs an entry another process is building waits for it, then reads what
was written instead of computing it again.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import socket
import time
from pathlib import Path

from geo_transfer.errors import DataError, is_no_space, no_space_error

log = logging.getLogger(__name__)

#: What to do about a cache directory on a full disk (the end of its :func:`~geo_transfer.errors.no_space_error`).
FULL_CACHE_FIX = ("free some space there, or give the cache a directory on a larger disk (paths.cache_dir, "
                  "GEO_TRANSFER_CACHE)")

#: How long a waiter waits without a sign of life from the builder, unless the caller says otherwise.
DEFAULT_TIMEOUT_S = 600.0


class BuildLock:
    """An exclusive lock on one cache group, held while its missing entries are computed *and* written.

    A second process that needs the group waits (polling) until the builder is done, then reads what it wrote,
    so no pair is matched twice. The lock is an ``flock`` on ``path``, which the kernel releases when the holder
    ends, however it ends; the file also holds the holder's ``{"pid", "host", "started"}`` (emptied on a clean
    release), so a waiter can name it, and tell that a builder died when it finds the record of another process
    left behind. The holder calls :meth:`beat` as it progresses (it touches the file at most every
    :attr:`HEARTBEAT_S` seconds); a waiter that sees no beat for ``timeout`` seconds stops with a
    :class:`~geo_transfer.errors.DataError` naming the builder (a hung process, or a dead node whose lock the
    shared file system has not released yet). Time since the last beat is measured on the waiter's clock from the
    moment it saw the file's mtime change, so clocks of different nodes need not agree.

    Args:
        path: the lock file (created if missing).
        timeout: seconds without a sign of life from the builder before a waiter gives up.
        what: what is being built, for messages.
        setting: the config key of ``timeout``, named in the message of a waiter that gives up.
    """

    HEARTBEAT_S = 2.0
    POLL_S = 0.2

    def __init__(self, path: str | Path, timeout: float = DEFAULT_TIMEOUT_S, what: str = "a cache entry",
                 setting: str | None = None) -> None:
        self.path, self.timeout, self.what, self.setting = Path(path), float(timeout), what, setting
        self.fd: int | None = None
        self._last_beat = 0.0
        self.waited_s = 0.0

    def _holder(self) -> dict | None:
        try:
            text = os.pread(self.fd, 4096, 0).decode(errors="replace").strip()
        except OSError:
            return None
        if not text:
            return None
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            return {"pid": "?", "host": "?", "started": "?"}

    @staticmethod
    def _describe(holder: dict | None) -> str:
        if not holder:
            return "another process"
        return f"pid {holder.get('pid')} on {holder.get('host')} (since {holder.get('started')})"

    def _open(self) -> bool:
        """Open the lock file, creating it if missing; whether this process created it. A full disk is one
        :class:`~geo_transfer.errors.DataError` naming the directory."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o666)
                return True
            except FileExistsError:
                self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
                return False
        except OSError as e:
            if is_no_space(e):
                raise self._no_space() from None
            raise

    def _no_space(self) -> DataError:
        return no_space_error(self.path, "the lock file", None, f"it is needed to build {self.what}; {FULL_CACHE_FIX}")

    def __enter__(self) -> BuildLock:
        created = self._open()
        start = time.monotonic()
        seen_mtime, seen_at, announced = None, start, False
        while True:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                pass
            now = time.monotonic()
            try:
                mtime = os.fstat(self.fd).st_mtime_ns
            except OSError:
                mtime = None
            if mtime != seen_mtime:
                seen_mtime, seen_at = mtime, now
            holder = self._holder()
            if not announced:
                log.info("waiting for %s: %s is building it", self.what, self._describe(holder))
                announced = True
            if now - seen_at > self.timeout:
                os.close(self.fd)
                self.fd = None
                raise DataError(
                    f"gave up waiting for {self.what} after {now - start:.0f} s: {self._describe(holder)} holds its "
                    f"lock {self.path} but has shown no progress for {now - seen_at:.0f} s "
                    f"({self.setting or 'timeout'}={self.timeout:g}); if that job is gone, delete the lock file "
                    "and run again, else raise the timeout")
            time.sleep(self.POLL_S)
        self.waited_s = time.monotonic() - start
        previous = self._holder()
        if previous is not None:
            log.warning("%s was being built by %s, which ended before it finished; building it here",
                        self.what, self._describe(previous))
        record = {"pid": os.getpid(), "host": socket.gethostname(),
                  "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        try:
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, json.dumps(record).encode(), 0)
        except OSError as e:  # a full disk: the lock file this process created is removed, not left empty
            if created:
                self.path.unlink(missing_ok=True)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
            if is_no_space(e):
                raise self._no_space() from None
            raise
        self._last_beat = time.monotonic()
        return self

    def beat(self) -> None:
        """Show that the build progresses (at most one file touch every :attr:`HEARTBEAT_S` seconds)."""
        now = time.monotonic()
        if self.fd is not None and now - self._last_beat >= self.HEARTBEAT_S:
            self._last_beat = now
            try:
                os.utime(self.fd)
            except OSError:
                pass

    def __exit__(self, *exc) -> None:
        if self.fd is None:
            return
        try:
            os.ftruncate(self.fd, 0)  # a clean release: no record of a builder is left behind
        finally:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
