"""Settings as dataclass fields: each field one key, its metadata the documentation and the
single-key check; the typed error that carries its key.

The scene schema (muscle_fenics/config/scene.py) and the numerical options that the discretisation
and the solvers read (muscle_fenics/core/options.py) are both made of such fields, so that a
setting is defined once: its default, its documentation and its range check live in one
place. :func:`check_fields` runs the checks of a dataclass' fields (from ``__post_init__``);
a failure raises :class:`SettingError` naming the field, which the scene reader prefixes
with its section (``grid.energy_sampling = 0.5: ...``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import field


class SettingError(ValueError):
    """A value that cannot be used; ``key`` names it (a field, or a key path)."""

    def __init__(self, key: str, value: object, reason: str):
        self.key = key
        self.value = value
        self.reason = reason
        shown = value if not isinstance(value, str) else repr(value)
        super().__init__(f"{key} = {shown}: {reason}" if key else reason)


def setting(default, doc: str, check=None, length: int | None = None):
    """A settings field: default, documentation, optional check (value -> reason or None),
    the length of a fixed-size array value."""
    meta = {"doc": doc, "check": check, "length": length}
    if isinstance(default, (list, dict)):
        raise TypeError("setting defaults must be immutable")
    if dataclasses.is_dataclass(default):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


def check_fields(obj) -> None:
    """Run the check of every field of the dataclass ``obj`` (None values are not checked);
    raises :class:`SettingError` with the field's name."""
    for f in dataclasses.fields(obj):
        check = f.metadata.get("check")
        value = getattr(obj, f.name)
        if check is not None and value is not None:
            reason = check(value)
            if reason:
                raise SettingError(f.name, value, reason)


def positive(v):
    return None if v > 0 else "must be > 0"


def non_negative(v):
    return None if v >= 0 else "must be >= 0"


def unit_interval(v):
    return None if 0.0 <= v <= 1.0 else "must be in [0, 1]"


def at_least(n):
    def check(v):
        return None if v >= n else f"must be >= {n}"

    return check


def all_positive(v):
    return None if all(x > 0 for x in v) else "every entry must be > 0"


def between(lo, hi, why=""):
    """A range check; ``hi`` bounds what this machine class can hold (say why)."""
    def check(v):
        if v < lo:
            return f"must be >= {lo}"
        return None if v <= hi else f"must be <= {hi}{why}"

    return check


def one_of(*allowed):
    def check(v):
        return None if v in allowed else "must be " + " or ".join(str(a) for a in allowed)

    return check


class OptionsTable(tuple):
    """A free table of (key, value-as-string) pairs, validated where it is used
    (``[solver.petsc]``: against PETSc, muscle_fenics/core/petsc.py)."""
