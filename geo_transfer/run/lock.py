"""One process per run directory (:class:`RunLock`, ``run.lock``), and which process of a multi-process run is the
one that takes it and writes the run's files (:func:`is_global_zero`).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from geo_transfer.errors import DataError

log = logging.getLogger(__name__)

LOCK_FILE = "run.lock"


class RunLockedError(DataError):
    """A run directory another live process is running in (:class:`RunLock`); the message names that process."""


def is_global_zero() -> bool:
    """Whether this process is rank 0 (also before the Trainer exists: Lightning reads the rank from
    ``RANK``, ``LOCAL_RANK`` or ``SLURM_PROCID``). Only rank 0 writes or removes a job's files."""
    from lightning.pytorch.utilities import rank_zero_only

    return getattr(rank_zero_only, "rank", 0) == 0




class RunLock:
    """One process at a time in a run directory: ``<run dir>/run.lock`` names the process running there.

    The file (JSON: ``pid``, ``host``, ``start`` of the process, ``time``, ``command``) is created atomically
    (``O_EXCL``) and removed when the process leaves the ``with`` block, on an error or a signal too. A lock left
    by a process that no longer runs on this host (its pid is dead, or now belongs to a younger process) is
    stale: it is replaced, with a warning. A lock of a live process, or of one on another host (which cannot be
    checked from here), is refused with :class:`RunLockedError`. Only rank 0 takes the lock (the other ranks are
    the same run).

    Args:
        run_dir: the run directory (created if missing).
    """

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_FILE
        self._held = False
        #: whether this process takes (and checks) the lock: rank 0 only, since a DDP rank that rank 0 started
        #: (Lightning's launcher) is the same run
        self.takes_lock = is_global_zero()

    def __enter__(self) -> RunLock:
        if self.takes_lock:
            self.acquire()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()

    def acquire(self) -> None:
        """Take the lock.

        Raises:
            RunLockedError: another live process (or one on another host) holds it; the message names it.
            DataError: the directory cannot be written.
        """
        from geo_transfer.run.prepare import writable_dir

        writable_dir(self.run_dir, "run directory")
        me = {"pid": os.getpid(), "host": socket.gethostname(), "start": _process_start(os.getpid()),
              "time": _now(), "command": " ".join(os.path.basename(a) if i == 0 else a
                                                  for i, a in enumerate(sys.argv))}
        for _ in range(50):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = _read_lock(self.path)
                if holder is None:  # being written this instant, or damaged: look again
                    if _age_s(self.path) > 10:
                        log.warning("removing %s: not a lock file", self.path)
                        self.path.unlink(missing_ok=True)
                    time.sleep(0.05)
                    continue
                reason = _stale(holder)
                if reason is None:
                    raise RunLockedError(_locked_message(self.run_dir, holder)) from None
                if _read_lock(self.path) == holder:  # nobody replaced it meanwhile
                    log.warning("%s: replacing the stale lock of pid %s on %s (%s)", self.run_dir, holder.get("pid"),
                                holder.get("host"), reason)
                    self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self._held = True
            return
        raise RunLockedError(f"{self.path}: cannot take the run directory's lock (it keeps changing); is another "
                             f"process starting in {self.run_dir}?")

    def release(self) -> None:
        """Remove the lock if this process holds it."""
        if self._held:
            self._held = False
            holder = _read_lock(self.path)
            if holder is not None and holder.get("pid") == os.getpid() and holder.get("host") == socket.gethostname():
                self.path.unlink(missing_ok=True)


    def check(self) -> None:
        """Raise :class:`RunLockedError` when a live process holds the lock (no lock is taken; on rank 0 only,
        like the lock itself)."""
        if not self.takes_lock:
            return
        holder = _read_lock(self.path)
        if holder is not None and _stale(holder) is None:
            raise RunLockedError(_locked_message(self.run_dir, holder))


def check_unlocked(run_dir: Path) -> None:
    """Raise :class:`RunLockedError` when a live process holds ``run_dir``'s lock (:meth:`RunLock.check`)."""
    RunLock(run_dir).check()


def _locked_message(run_dir: Path, holder: Mapping[str, Any]) -> str:
    command = f", `{holder['command']}`" if holder.get("command") else ""
    return (f"run directory {run_dir} is in use by pid {holder.get('pid')} on {holder.get('host')} (since "
            f"{holder.get('time', '?')}{command}): wait for it to finish, or give this run another directory "
            f"(hydra.run.dir=...); if that process is gone, remove {run_dir / LOCK_FILE}")


def _read_lock(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else None


def _stale(holder: Mapping[str, Any]) -> str | None:
    """Why a lock's process is gone (``None``: it may still run: alive here, or on another host)."""
    if holder.get("host") != socket.gethostname():
        return None
    pid = int(holder["pid"])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return f"pid {pid} is not running"
    except PermissionError:  # alive, another user's
        pass
    start = _process_start(pid)
    if holder.get("start") is not None and start is not None and start != holder["start"]:
        return f"pid {pid} now belongs to another process"
    return None


def _process_start(pid: int) -> int | None:
    """A process's start time in clock ticks since boot (Linux ``/proc``; ``None`` elsewhere), which tells a
    reused pid from the process that held a lock."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[19])


def _age_s(path: Path) -> float:
    try:
        return time.time() - path.stat().st_mtime
    except OSError:
        return 0.0


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S")
