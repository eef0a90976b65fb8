"""Argument checks shared by the core: shapes and finiteness, with errors that name the argument."""

from __future__ import annotations

import numpy as np

from asvops.errors import InputError, ShapeError


def as_array(value: object, name: str, shape: tuple[int | None, ...], *, finite: bool = True) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (None: any length), or a ShapeError/InputError naming ``name``."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ShapeError(f"{name}: expected shape {want}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains NaN or infinity: {arr!r}")
    return arr
