"""OpenSim storage files (.sto, .mot): read a column, write the tendon force.

The format (OpenSim's Storage, version 1): header lines (a name, ``version=1``,
``nRows=N``, ``nColumns=M``, ``inDegrees=no``, free text), a line ``endheader``, a line of
tab-separated column labels whose first is ``time``, then N rows of M tab-separated numbers.
Older .mot files may separate by spaces; both are read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from muscle_fenics.core.files import write_atomically


class StorageError(ValueError):
    """An unreadable storage file; ``key`` is the scene key that named it."""

    def __init__(self, key: str, value: object, reason: str):
        self.key, self.value, self.reason = key, value, reason
        super().__init__(f"{key} = {value!r}: {reason}")


def read_sto(path: Path, key: str = "activation.file") -> tuple[list[str], np.ndarray]:
    """(labels, data (rows, columns)) of a storage file."""
    try:
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise StorageError(key, str(path), f"cannot read it ({exc})") from None
    try:
        end = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader")
    except StopIteration:
        raise StorageError(key, str(path), "has no 'endheader' line (not an OpenSim "
                           "storage file)") from None
    body = [line for line in lines[end + 1:] if line.strip()]
    if len(body) < 2:
        raise StorageError(key, str(path), "has no data rows after its column labels")
    split = (lambda s: s.split("\t")) if "\t" in body[0] else (lambda s: s.split())
    labels = [c.strip() for c in split(body[0])]
    if labels[0].lower() != "time":
        raise StorageError(key, str(path), f"the first column must be 'time', not "
                           f"{labels[0]!r}")
    try:
        data = np.array([[float(v) for v in split(r)] for r in body[1:]])
    except ValueError:
        raise StorageError(key, str(path), "holds a value that is not a number") from None
    if data.ndim != 2 or data.shape[1] != len(labels):
        raise StorageError(key, str(path), "rows must have one value per column label")
    bad = np.argwhere(~np.isfinite(data))
    if len(bad):
        row, col = (int(v) for v in bad[0])
        raise StorageError(key, str(path), f"data row {row + 1}, column {labels[col]!r}: "
                           f"{data[row, col]} is not a finite number")
    promised = _header_rows(lines[:end])
    if promised is not None and promised != len(data):
        raise StorageError(key, str(path), f"holds {len(data)} rows, its header says "
                           f"nRows={promised} (the file is cut short or padded)")
    return labels, data


def _header_rows(header: list[str]) -> int | None:
    """nRows of the header (None: not given or not a number)."""
    for line in header:
        name, _, value = line.partition("=")
        if name.strip().lower() == "nrows":
            try:
                return int(value.strip())
            except ValueError:
                return None
    return None


def write_sto(path: Path, name: str, labels: list[str], data: np.ndarray,
              comment: str = "") -> None:
    """A storage file OpenSim's plotter opens (tab separated, ``inDegrees=no``)."""
    data = np.asarray(data, dtype=np.float64).reshape(-1, len(labels))
    head = [name, "version=1", f"nRows={len(data)}", f"nColumns={len(labels)}",
            "inDegrees=no"]
    if comment:
        head.append(comment)
    lines = [*head, "endheader", "\t".join(labels)]
    lines += ["\t".join(f"{v:.10g}" for v in row) for row in data]
    write_atomically(Path(path), "\n".join(lines) + "\n")
