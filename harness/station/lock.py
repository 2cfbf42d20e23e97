"""Before an acceptance touches its station: one station, one acceptance — an exclusive,
non-blocking ``flock`` per station — and the reports folder must exist. Light on imports, so
``harness accept`` refuses a busy station within a fraction of a second, before pytest starts.

Where the lock lives, and why:

- a **real station** is a physical resource, shared whatever reports folder or copy of the
  station file a run uses, so its lock is keyed by the station id alone:
  ``<lock dir>/accel-passport.station-<station_id>.lock``;
- the **simulated station** is built afresh by every run (nothing physical is shared); what two
  ``harness accept --sim`` runs share is their reports folder, so the lock is keyed by the
  resolved reports folder: ``<lock dir>/accel-passport.sim-<sha256(folder)[:16]>.lock``.

The lock dir is ``$HARNESS_LOCK_DIR`` if set, else ``/run/lock`` (the FHS place for locks on
shared resources; a tmpfs, emptied at boot) when it is a writable folder, else the system temp
folder. Keeping locks out of the reports folder means a read-only or full reports folder is
reported by the code that writes reports, and locks never litter the reports.

The file holds the holder's pid, host, start time (UTC) and command, so a refused run names
who has the station. ``flock`` is released by the kernel when the holder exits, however it
exits (SIGKILL included); a stale file left by a killed holder is simply locked and rewritten
by the next run. A holder removes its file when it releases the lock (while still holding it;
the next one re-checks, after locking, that it locked the file that is at the path).

On a real station the serial port is a second line of defence: ``open_serial`` opens ttys with
``exclusive=True`` (pyserial's ``flock`` on the tty), so even two harnesses with different
station ids on one table cannot interleave commands.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import hashlib
import json
import os
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from harness.core.errors import HarnessError
from harness.station.seal import StorageError

LOCK_DIR_ENV = "HARNESS_LOCK_DIR"
PREFIX = "accel-passport."
#: How long a refused run waits for a holder that has just locked to write its name.
HOLDER_WAIT_S = 0.2


def check_reports_dir(reports_dir: Path) -> None:
    """The reports folder must exist (a folder the user names is never created silently)."""
    if not reports_dir.exists():
        raise StorageError(f"reports folder {reports_dir}: does not exist (create it, or pass "
                           "an existing --reports-dir)")
    if not reports_dir.is_dir():
        raise StorageError(f"reports folder {reports_dir}: is not a folder")
    if not os.access(reports_dir, os.W_OK | os.X_OK):  # root too gets EROFS here
        try:
            read_only = bool(os.statvfs(reports_dir).f_flag & os.ST_RDONLY)
        except OSError:
            read_only = False
        why = os.strerror(errno.EROFS) if read_only else os.strerror(errno.EACCES)
        raise StorageError(f"reports folder {reports_dir}: not writable ({why})")


class StationBusy(HarnessError):
    """Another process holds the station's lock; the message names it."""


class LockError(HarnessError):
    """The lock file could not be created or locked (not because it is held)."""


def lock_dir(env: dict[str, str] | None = None) -> Path:
    """``$HARNESS_LOCK_DIR``, else ``/run/lock`` when writable, else the temp folder."""
    environ = os.environ if env is None else env
    given = environ.get(LOCK_DIR_ENV)
    if given:
        return Path(given)
    run_lock = Path("/run/lock")
    if run_lock.is_dir() and os.access(run_lock, os.W_OK | os.X_OK):
        return run_lock
    return Path(tempfile.gettempdir())


def station_lock_path(station_id: str, *, sim: bool = False, reports_dir: Path | None = None,
                      folder: Path | None = None) -> Path:
    """The lock file of a real station (by id) or of the simulated one (by reports folder)."""
    where = folder if folder is not None else lock_dir()
    if sim:
        if reports_dir is None:
            raise ValueError("the simulated station's lock needs the reports folder")
        key = hashlib.sha256(str(reports_dir.resolve()).encode()).hexdigest()[:16]
        return where / f"{PREFIX}sim-{key}.lock"
    return where / f"{PREFIX}station-{station_id}.lock"


def _one_line(text: str, limit: int = 200) -> str:
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


def holder_record(command: str | None = None) -> dict[str, Any]:
    """Who holds the lock: pid, host, start time (UTC, ISO 8601), command line."""
    return {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "since_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": _one_line(command if command is not None else " ".join(sys.argv)),
    }


def _read_holder(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def describe_holder(holder: dict[str, Any] | None) -> str:
    if holder is None:
        return "another process (it has not recorded its name yet)"
    pid, host = holder.get("pid", "?"), holder.get("host", "?")
    since, command = holder.get("since_utc", "?"), holder.get("command", "")
    text = f"pid {pid} on {host} since {since}"
    return f"{text} ({_one_line(str(command), 120)})" if command else text


#: Locks this process holds, by path: acquiring one again (``harness accept`` locks before
#: starting pytest, the plugin inside it locks again) nests instead of refusing itself.
_HELD: dict[Path, StationLock] = {}


class StationLock:
    """A held station lock; :meth:`release` (or process exit) frees it. Acquired again by the
    same process, it nests: the file is unlocked when the outermost holder releases it."""

    def __init__(self, path: Path, fd: int, what: str) -> None:
        self.path = path
        self.what = what
        self._fd: int | None = fd
        self._depth = 1

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is None:
            return
        self._depth -= 1
        if self._depth > 0:
            return
        fd, self._fd = self._fd, None
        _HELD.pop(self.path, None)
        try:
            with contextlib.suppress(OSError):
                st, here = os.fstat(fd), os.stat(self.path)
                if (st.st_dev, st.st_ino) == (here.st_dev, here.st_ino):
                    os.unlink(self.path)  # still ours: remove it while holding the lock
        finally:
            os.close(fd)

    def __enter__(self) -> StationLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def acquire(path: Path, what: str, *, command: str | None = None) -> StationLock:
    """Lock ``path`` for ``what`` (e.g. "station sim") at once, or raise :class:`StationBusy`
    naming the holder; :class:`LockError` when the file cannot be created or locked."""
    path = Path(os.path.abspath(path))
    mine = _HELD.get(path)
    if mine is not None and mine.held:
        mine._depth += 1
        return mine
    for _ in range(5):  # a holder may remove the file between our open and our flock
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise LockError(f"{what}: cannot create lock file {path} "
                            f"({exc.strerror or os.strerror(exc.errno or 0)})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise LockError(f"{what}: cannot lock {path} ({exc.strerror})") from None
            raise StationBusy(f"{what} is in use by {describe_holder(_wait_holder(path))}; "
                              f"lock file {path}") from None
        try:
            st, here = os.fstat(fd), os.stat(path)
        except FileNotFoundError:
            os.close(fd)
            continue
        if (st.st_dev, st.st_ino) != (here.st_dev, here.st_ino):
            os.close(fd)  # removed and re-created meanwhile: lock the file that is there
            continue
        try:
            data = json.dumps(holder_record(command), sort_keys=True).encode() + b"\n"
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
        except OSError as exc:
            os.close(fd)
            raise LockError(f"{what}: cannot write lock file {path} ({exc.strerror})") from None
        lock = _HELD[path] = StationLock(path, fd, what)
        return lock
    raise LockError(f"{what}: lock file {path} keeps being replaced; try again")


def sim_station_lock(reports_dir: Path) -> StationLock:
    """The simulated station's lock, keyed by the (resolved) reports folder."""
    folder = reports_dir.resolve()
    return acquire(station_lock_path("sim", sim=True, reports_dir=folder),
                   f"station sim (reports folder {folder})")


def station_lock(station_id: str) -> StationLock:
    """A real station's lock, keyed by its station id."""
    return acquire(station_lock_path(station_id), f"station {station_id}")


def _wait_holder(path: Path) -> dict[str, Any] | None:
    """The holder's record; a holder that has just locked gets a moment to write it."""
    deadline = time.monotonic() + HOLDER_WAIT_S
    while True:
        holder = _read_holder(path)
        if holder is not None and _alive(holder.get("pid")):
            return holder
        if time.monotonic() >= deadline:
            return holder
        time.sleep(0.01)


def _alive(pid: object) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
