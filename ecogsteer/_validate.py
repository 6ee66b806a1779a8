"""The argument checks every layer shares: memory, sampling rate, read-only arrays.

One definition each, so that the same value is accepted or refused in the
same way by the numerical core, the readers, the pipelines and the figures;
callers pass the error class of their layer (:class:`~ecogsteer.errors.ModelError` in the core,
:class:`~ecogsteer.errors.EstimationError`, :class:`~ecogsteer.errors.PipelineError`
…) and the name of the argument as the user wrote it (``"memory"``,
``"[estimate] memory"``, ``"--sfreq"``).  Wrong *types* raise ``TypeError``
only where the caller asks for it; the messages are the same either way.

Examples
--------
>>> as_memory("full"), as_memory(20)
(None, 20)
>>> as_memory(-1)
Traceback (most recent call last):
...
ecogsteer.errors.ModelError: memory must be "full" or a non-negative integer, got -1
>>> as_sfreq(512), as_sfreq(None, optional=True)
(512.0, None)
>>> as_sfreq(0, key="--sfreq")
Traceback (most recent call last):
...
ecogsteer.errors.ModelError: --sfreq must be a positive sampling rate in Hz, got 0
>>> frozen([1, 2]).flags.writeable
False
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ModelError

__all__ = ["as_memory", "as_sfreq", "frozen"]


def as_memory(memory, *, key: str = "memory", error=ModelError, allow_none: bool = True) -> int | None:
    """``None``/``"full"`` → None (full memory); an integer ``J >= 0`` → ``J``; anything else → ``error``.

    Parameters
    ----------
    memory : None, "full" or int
    key : str
        The argument's name in the message.
    error : type
        Exception class raised.
    allow_none : bool
        Accept ``None`` as full memory (the file contracts write ``"full"``).
    """
    if (memory is None and allow_none) or (isinstance(memory, str) and memory.strip().lower() == "full"):
        return None
    if isinstance(memory, bool) or not isinstance(memory, (int, np.integer)) or memory < 0:
        raise error(f'{key} must be "full" or a non-negative integer, got {memory!r}')
    return int(memory)


def as_sfreq(sfreq, *, key: str = "sfreq", error=ModelError, optional: bool = False) -> float | None:
    """A sampling rate: a finite number ``> 0`` (Hz), not a string or a boolean; ``None`` if ``optional``."""
    if sfreq is None and optional:
        return None
    if isinstance(sfreq, (bool, str, bytes)) or not isinstance(sfreq, (int, float, np.integer, np.floating)):
        raise error(f"{key} must be a positive sampling rate in Hz, got {sfreq!r}")
    fs = float(sfreq)
    if not math.isfinite(fs) or fs <= 0:
        raise error(f"{key} must be a positive sampling rate in Hz, got {sfreq!r}")
    return fs


def frozen(a, dtype=float) -> np.ndarray | None:
    """A read-only copy of ``a`` as an array of ``dtype`` (``None`` stays None; ``dtype=None`` keeps the type).

    A read-only memory map of that dtype is kept as it is, not copied: the
    arrays of a recording longer than memory stay on disk.
    """
    if a is None:
        return None
    if isinstance(a, np.memmap) and not a.flags.writeable and (dtype is None or a.dtype == np.dtype(dtype)):
        return a
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a
