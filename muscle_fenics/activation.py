"""Activation a(t) ∈ [0, 1], uniform over the muscle (paper: from EMG, sent every step).

Sources (``[activation]``, exactly one): ``constant``; ``ramp`` a0 → a1 linearly between t0
and t1; ``file``, a CSV with header ``time_s,activation`` interpolated linearly and held
constant outside its time range. A bad file gives an error naming the file, row and value.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from muscle_fenics.scene import ActivationSection, Scene, SceneError


class Activation:
    """a(t) as a callable; ``describe()`` says where it comes from."""

    def __init__(self, times: np.ndarray, values: np.ndarray, source: str):
        self.times = np.asarray(times, dtype=np.float64)
        self.values = np.asarray(values, dtype=np.float64)
        self.source = source

    def __call__(self, t: float) -> float:
        return float(np.interp(t, self.times, self.values))

    def describe(self) -> str:
        return self.source


def read_activation_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    key = "activation.file"
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise SceneError(key, str(path), f"cannot read: {exc.strerror}") from None
    if not rows or [c.strip() for c in rows[0][:2]] != ["time_s", "activation"]:
        raise SceneError(key, str(path), "the header must be time_s,activation")
    times, values = [], []
    for i, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        try:
            t, a = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            raise SceneError(key, str(path), f"row {i} is not two numbers: {row}") from None
        if not (np.isfinite(t) and np.isfinite(a)) or not 0.0 <= a <= 1.0:
            raise SceneError(key, str(path), f"row {i}: activation {a} is not in [0, 1]")
        if times and t <= times[-1]:
            raise SceneError(key, str(path), f"row {i}: time {t} does not increase")
        times.append(t)
        values.append(a)
    if not times:
        raise SceneError(key, str(path), "holds no rows")
    return np.array(times), np.array(values)


def make_activation(scene: Scene) -> Activation:
    act: ActivationSection = scene.activation
    if act.file is not None:
        path = scene.resolve(act.file)
        t, a = read_activation_csv(path)
        return Activation(t, a, f"file {path.name} ({len(t)} samples)")
    if act.ramp is not None:
        r = act.ramp
        t1 = r.t1 if r.t1 > r.t0 else r.t0 + 1e-12
        source = f"ramp {r.a0} -> {r.a1} over [{r.t0}, {r.t1}] s"
        return Activation([r.t0, t1], [r.a0, r.a1], source)
    c = 0.0 if act.constant is None else act.constant
    return Activation([0.0], [c], f"constant {c}")
