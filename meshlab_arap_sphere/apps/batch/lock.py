"""The OUTDIR lock: one batch per output folder at a time."""
from __future__ import annotations

import errno
import os
import socket

from ...errors import BatchError
from .files import LOCK_NAME, remove


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True



class OutdirLock:
    """Exclusive lock on an output folder for the duration of one batch.

    The lock file is created with ``O_EXCL`` and holds ``"<pid> <host>"``; the
    holder also keeps an ``flock`` on it, so a lock whose holder died is
    recognised as stale even if its pid was reused, and two processes taking
    over the same stale lock cannot both win.

    Parameters
    ----------
    outdir : str
        Existing output folder.
    log : callable(str), optional

    Raises
    ------
    BatchError
        From :meth:`acquire` when a live process holds the lock.
    """

    def __init__(self, outdir, log=None):
        self.path = os.path.join(outdir, LOCK_NAME)
        self.log = log or (lambda _m: None)
        self.fd = None

    def _holder(self, fd):
        try:
            text = os.pread(fd, 200, 0).decode("utf-8", "replace").split()
            return int(text[0]), (text[1] if len(text) > 1 else "")
        except (OSError, ValueError, IndexError):
            return None, ""

    def acquire(self):
        import fcntl

        host = socket.gethostname()
        for _ in range(20):
            created = True
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                created = False
                try:
                    fd = os.open(self.path, os.O_RDWR)
                except FileNotFoundError:
                    continue                       # released meanwhile: try again
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                flocked = True
            except BlockingIOError:
                flocked = False
            except OSError as exc:                 # no flock on this filesystem
                if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                    os.close(fd)
                    raise
                flocked = None
            try:
                same_file = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same_file = False
            if not same_file:                      # lost a race with a release: retry
                os.close(fd)
                continue
            pid, holder_host = self._holder(fd)
            if not created:
                held = flocked is False or (flocked is None and pid is not None and holder_host == host
                                            and _pid_alive(pid))
                if held:
                    os.close(fd)
                    who = f"pid {pid} on {holder_host}" if pid is not None else "another process"
                    raise BatchError(
                        f"output folder {os.path.dirname(self.path)} is in use by another batch "
                        f"({who}; lock file {self.path}); wait for it to finish, or delete the "
                        "lock file if no batch is running")
                self.log(f"taking over the stale lock {self.path} (was {pid} on {holder_host or '?'})")
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {host}\n".encode(), 0)
            os.fsync(fd)
            self.fd = fd
            return self
        raise BatchError(f"could not take the lock {self.path} (it keeps changing)")

    def release(self):
        if self.fd is not None:
            remove(self.path)                     # unlink while still holding the flock
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
