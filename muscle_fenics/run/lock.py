"""The output folder's lock: one command writes into a folder at a time.

``run``, ``run --resume``, ``run --overwrite``, ``register`` and ``bench`` hold an advisory
lock (``fcntl.flock``) on ``DIR/.muscle-fenics.lock`` while they write; the file names the
holder (pid, host, command, start time). The operating system releases the lock when its
process ends, however it ends, so a lock left by a crash or a SIGKILL is stale and taken
over; the file itself is removed on a normal exit. On MPI rank 0 holds it and the ranks
learn the outcome together. A second command on a held folder is refused with one line
naming the holder, before it loads its scene (:meth:`FolderLock.held_by`).
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

NAME = ".muscle-fenics.lock"


class FolderLock:
    """The lock of one output folder (rank 0 holds the file; see the module docstring)."""

    def __init__(self, out: Path, comm):
        self.path = Path(out) / NAME
        self.comm = comm
        self._file = None

    def acquire(self, command: str) -> str | None:
        """Take the lock (collective); the reason it is held by another command, or None."""
        why = None
        if self.comm.rank == 0:
            why = self._take(command)
        return self.comm.bcast(why, root=0)

    def held_by(self) -> str | None:
        """Why the folder is in use by another command, or None, without taking the lock or
        creating anything (collective): a command can be refused before it loads anything."""
        why = None
        if self.comm.rank == 0 and self.path.is_file():
            try:
                f = open(self.path)
            except OSError:
                f = None
            if f is not None:
                try:
                    fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
                except BlockingIOError:
                    why = self._holder_text(f)
                finally:
                    f.close()  # closing drops a shared lock taken here
        return self.comm.bcast(why, root=0)

    def _holder_text(self, f) -> str:
        f.seek(0)
        holder = f.read().strip()
        try:
            h = json.loads(holder)
            who = (f"process {h['pid']} on {h['host']} ({h['command']}, started "
                   f"{h['started']})")
        except (ValueError, KeyError, TypeError):
            who = "another process"
        return (f"--out {self.path.parent} is in use by {who}: wait for it to end, or "
                "choose another folder")

    def _take(self, command: str) -> str | None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return f"--out {self.path.parent} cannot be created ({exc.strerror})"
        for _ in range(10):  # a holder may remove the file between our open and our lock
            try:
                f = open(self.path, "a+")
            except OSError as exc:
                return f"--out {self.path.parent}: its lock cannot be written ({exc.strerror})"
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                break
            try:
                same = os.fstat(f.fileno()).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return self._hold(f, command)
            f.close()
        else:
            return f"--out {self.path.parent}: its lock file keeps changing"
        try:
            return self._holder_text(f)
        finally:
            f.close()

    def _hold(self, f, command: str) -> None:
        f.seek(0)
        f.truncate()
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                   "started": time.strftime("%Y-%m-%d %H:%M:%S"),
                   "argv": sys.argv[1:]}, f)
        f.flush()
        self._file = f
        return None

    def release(self) -> None:
        """Remove the file and drop the lock (rank 0; a no-op where it is not held)."""
        if self._file is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            self._file.close()
            self._file = None
