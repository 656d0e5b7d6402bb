"""Writing outputs when the disk may refuse: one error naming the file and the errno, no
temporary file left, and every rank told.

A write that fails (a full disk, a quota, a folder removed under the run) raises
:class:`OutputError`, an ``OSError`` whose message is ``PATH: reason (errno N NAME)``. Atomic
replacements (:func:`write_atomically`) write a temporary file beside the target and rename
it; on failure the temporary file is removed and the target keeps its previous content.
:func:`collectively` runs a write on every rank (or the ranks that do it) and raises the same
error on all of them when any rank failed, so that no rank proceeds into a collective that
a failed rank will never reach.
"""

from __future__ import annotations

import errno
from pathlib import Path


class OutputError(OSError):
    """An output that could not be written; the message names the file and the errno."""


def describe(path, exc: OSError) -> str:
    """``PATH: reason (errno N NAME)`` of an OSError met writing ``path``."""
    reason = exc.strerror or str(exc)
    code = f" (errno {exc.errno} {errno.errorcode.get(exc.errno, '')})" if exc.errno else ""
    return f"{path}: {reason}{code}"


def write_atomically(path: Path, text: str) -> None:
    """``path`` replaced by ``text`` through a temporary file (removed if anything fails)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(describe(path, exc)) from None


def collectively(comm, write, path) -> object:
    """``write()`` on this rank; if it failed on any rank, :class:`OutputError` on every rank
    (the first failing rank's message; ``path`` names the output for an error that does
    not)."""
    message, result = "", None
    try:
        result = write()
    except OutputError as exc:
        message = str(exc)
    except OSError as exc:
        message = describe(getattr(exc, "filename", None) or path, exc)
    messages = [m for m in comm.allgather(message) if m]
    if messages:
        raise OutputError(messages[0])
    return result

