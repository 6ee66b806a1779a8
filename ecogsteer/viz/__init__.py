"""Visualisation at the edge of ecogsteer: Rerun streams and matplotlib figures.

The modules of this sub-package take plain data — NumPy arrays and the dicts
found in the contract files ``estimates.npz``, ``steering.npz`` and
``summary.json`` — and know nothing of how they were computed.  The numerical
core never imports them.

- :mod:`ecogsteer.viz.rerun`: live or saved Rerun recordings (rerun-sdk 0.41).
- :mod:`ecogsteer.viz.figures`: matplotlib figures (Agg canvas, no display).

The sub-modules are not imported here, so that ``import ecogsteer.viz`` pulls
in neither matplotlib nor Rerun.
"""

from __future__ import annotations

import numpy as np

__all__ = ["as_array", "as_names", "group_warnings"]


def as_array(value, name: str, *, ndim: int | tuple[int, ...], shape: tuple | None = None,
             allow_nan: bool = False) -> np.ndarray:
    """Validate a finite float array of a given dimensionality (and shape).

    Parameters
    ----------
    value : array_like
        The input.
    name : str
        What to call it in error messages.
    ndim : int or tuple of int
        The accepted number(s) of dimensions.
    shape : tuple of (int or None), optional
        Expected length along each axis (``None`` = any); only checked when
        its length equals the array's ``ndim``.
    allow_nan : bool
        Accept NaN (a value that is missing, e.g. not verified); ±inf never.

    Returns
    -------
    ndarray of float64

    Raises
    ------
    ValueError
        If the input is not numeric, has the wrong shape, or contains NaN/inf.
    """
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} is not a numeric array: {exc}") from None
    allowed = (ndim,) if isinstance(ndim, int) else tuple(ndim)
    if a.ndim not in allowed:
        want = " or ".join(f"{d}-D" for d in allowed)
        raise ValueError(f"{name} must be {want}, got shape {a.shape}")
    if shape is not None and len(shape) == a.ndim:
        for axis, (got, want) in enumerate(zip(a.shape, shape)):
            if want is not None and got != want:
                raise ValueError(f"{name} must have length {want} along axis {axis}, got shape {a.shape}")
    bad_mask = np.isinf(a) if allow_nan else ~np.isfinite(a)
    if bad_mask.any():
        bad = np.argwhere(bad_mask)[0]
        raise ValueError(f"{name} contains non-finite values (first at index {tuple(int(i) for i in bad)})")
    return a


def as_names(names, n: int | None = None, what: str = "channels") -> list[str]:
    """Validate a sequence of ``n`` distinct, non-empty names (channel names).

    Raises
    ------
    ValueError
        If the count differs from ``n``, a name is empty, or names repeat.
    """
    if isinstance(names, str):
        raise ValueError(f"{what} must be a sequence of names, got a single string {names!r}")
    out = [str(c) for c in np.asarray(names, dtype=object).ravel()] if names is not None else []
    if n is not None and len(out) != n:
        raise ValueError(f"{what} has {len(out)} names, expected {n}")
    if any(not c for c in out):
        raise ValueError(f"{what} contains an empty name")
    if len(set(out)) != len(out):
        dup = sorted({c for c in out if out.count(c) > 1})
        raise ValueError(f"{what} contains duplicate names: {dup}")
    return out


def group_warnings(warnings) -> list[str]:
    """Fold the per-channel warnings "… all N windows of channel X are flagged (…) …" into one line each.

    With 84 channels a model can carry 84 such warnings; the report and the
    Rerun log show one line per group, naming the channels.

    Examples
    --------
    >>> group_warnings(["pre: all 3 windows of channel G1 are flagged (low_r2 3); uses them all",
    ...                 "pre: all 3 windows of channel G2 are flagged (low_r2 3); uses them all", "other"])
    ['pre: every window of 2 channels is flagged; uses them all: G1, G2', 'other']
    """
    import re

    pat = re.compile(r"^(?P<pre>.*?)all (?P<n>\d+) windows of channel (?P<ch>.+?) are flagged \((?P<why>[^)]*)\)"
                     r"(?P<post>.*)$")
    out, groups = [], {}
    for w in warnings:
        m = pat.match(str(w))
        if m is None:
            out.append(str(w))
            continue
        key = (m["pre"], m["post"])
        if key not in groups:
            groups[key] = []
            out.append(key)
        groups[key].append(m["ch"])
    res = []
    for item in out:
        if isinstance(item, tuple):
            chans = groups[item]
            if len(chans) == 1:
                res.append(f"{item[0]}every window of channel {chans[0]} is flagged{item[1]}")
            else:
                res.append(f"{item[0]}every window of {len(chans)} channels is flagged{item[1]}: "
                           + ", ".join(chans))
        else:
            res.append(item)
    return res


def __getattr__(name: str):
    # ``ecogsteer.viz.figures`` / ``.rerun`` without importing them first (PEP 562): loaded on first access
    if name in ("figures", "rerun"):
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'ecogsteer.viz' has no attribute {name!r}")
