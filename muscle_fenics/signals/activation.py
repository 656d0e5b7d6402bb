"""Activation a(t) ∈ [0, 1], uniform over the muscle (paper: from EMG, sent every step).

Sources (``[activation]``, exactly one): ``constant``; ``ramp`` a0 → a1 linearly between t0
and t1; ``file``, a CSV with header ``time_s,activation`` or a column of an OpenSim .sto/.mot
file, interpolated linearly and held constant outside its time range; ``emg``, a raw EMG
record processed to activation (muscle_fenics/signals/emg.py, assembled by describe.py). A bad
file gives an error naming the file, row and value.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


class Activation:
    """a(t) as a callable, a pure function of time (a live feed's value is held by
    muscle_fenics/physics/loads.py); ``describe()`` says where it comes from."""

    def __init__(self, times: np.ndarray, values: np.ndarray, source: str,
                 warnings: tuple[str, ...] = ()):
        self.times = np.asarray(times, dtype=np.float64)
        self.values = np.asarray(values, dtype=np.float64)
        self.source = source
        self.warnings = tuple(warnings)
        self.stream_only = False
        """No values of its own: only a stream (``run --stream``) can drive it."""

    def __call__(self, t: float) -> float:
        return float(np.interp(t, self.times, self.values))

    def describe(self) -> str:
        return self.source

    def held_outside(self, t_end: float) -> Activation:
        """Itself, with a warning where its samples do not cover [0, t_end]: a(t) is held at
        its first value before them and at its last after them (the documented rule)."""
        t0, t1 = float(self.times[0]), float(self.times[-1])
        held = []
        if t0 > 0:
            held.append(f"a = {self.values[0]:.4g} before its first sample at {t0:.6g} s")
        if t1 < t_end:
            held.append(f"a = {self.values[-1]:.4g} after its last sample at {t1:.6g} s")
        if held:
            self.warnings += (f"the activation {self.source} does not cover the run "
                              f"[0, {t_end:.6g}] s: held at " + " and ".join(held),)
        return self


class ActivationFileError(ValueError):
    """An activation CSV that cannot be used (the message says which row and why)."""


def read_activation_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:  # a spreadsheet's BOM too
            rows = list(csv.reader(f))
    except OSError as exc:
        raise ActivationFileError(f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ActivationFileError("is not UTF-8 text") from None
    if not rows or [c.strip() for c in rows[0][:2]] != ["time_s", "activation"]:
        raise ActivationFileError("the header must be time_s,activation")
    times, values = [], []
    for i, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        try:
            t, a = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            raise ActivationFileError(f"row {i} is not two numbers: {row}") from None
        if not np.isfinite(t):
            raise ActivationFileError(f"row {i}: time {t} is not a finite number")
        if not 0.0 <= a <= 1.0:  # NaN too
            raise ActivationFileError(f"row {i}: activation {a} is not in [0, 1]")
        if times and t <= times[-1]:
            raise ActivationFileError(f"row {i}: time {t} does not increase")
        times.append(t)
        values.append(a)
    if not times:
        raise ActivationFileError("holds no rows")
    return np.array(times), np.array(values)


def from_file(path: Path) -> Activation:
    t, a = read_activation_csv(path)
    return Activation(t, a, f"file {path.name} ({len(t)} samples)")


def from_storage(path: Path, column: str | None) -> Activation:
    """A column of an OpenSim .sto/.mot file (excitations or activations, in [0, 1])."""
    from muscle_fenics.signals.opensim import read_sto

    labels, data = read_sto(path)
    name = column or (labels[1] if len(labels) > 1 else None)
    if name not in labels[1:]:
        raise ActivationFileError(f"column {name!r} is not in {path.name} (columns: "
                                  f"{', '.join(labels[1:])})")
    t, a = data[:, 0], data[:, labels.index(name)]
    if np.any(np.diff(t) <= 0):
        raise ActivationFileError("its times do not increase")
    if np.any((a < 0) | (a > 1)):
        i = int(np.flatnonzero((a < 0) | (a > 1))[0])
        raise ActivationFileError(f"column {name!r}, data row {i + 1}: {a[i]} is outside "
                                  "[0, 1]")
    return Activation(t, a, f"OpenSim {path.name}:{name} ({len(t)} samples)")


def ramp(t0: float, t1: float, a0: float, a1: float) -> Activation:
    """a0 up to t0, linear to a1 at t1, a1 after."""
    return Activation([t0, t1 if t1 > t0 else t0 + 1e-12], [a0, a1],
                      f"ramp {a0} -> {a1} over [{t0}, {t1}] s")


def constant(a: float) -> Activation:
    return Activation([0.0], [a], f"constant {a}")
