"""The one error hierarchy of ecogsteer.

Every error that ecogsteer raises on purpose derives from :class:`EcogsteerError`;
the command line catches it and prints its message as one line (exit status 2).
Each subclass also derives from ``ValueError``, so code written against the
earlier ``ValueError`` subclasses keeps working.  Wrong *types* raise the
built-in ``TypeError``.

==========================  ==========================================
class                       raised for
==========================  ==========================================
:class:`ModelError`         an invalid model or core argument (names it)
:class:`DivergenceError`    a simulation that left the float64 range
:class:`ProblemError`       an invalid steering problem (names the key)
:class:`RecordingError`     an unreadable recording (names the file)
:class:`EstimationError`    a window that cannot be fitted
:class:`SelectionError`     no pre-ictal / ictal model can be picked
:class:`PipelineError`      an invalid pipeline file (names the key)
:class:`DatasetError`       a dataset that cannot be fetched or checked
:class:`OutputError`        an output that cannot be written (names it)
:class:`LimitError`         a request too large for this machine
:class:`ControlError`       a network-control request that cannot be met
:class:`WorkerError`        a worker process that died while fitting windows
==========================  ==========================================
"""

from __future__ import annotations

__all__ = ["EcogsteerError", "ModelError", "DivergenceError", "ProblemError", "RecordingError",
           "EstimationError", "SelectionError", "PipelineError", "DatasetError", "OutputError", "LimitError",
           "ControlError", "WorkerError"]


class EcogsteerError(ValueError):
    """Base class of every error ecogsteer raises on purpose (invalid input or an impossible request)."""


class ModelError(EcogsteerError):
    """An invalid model or argument of the numerical core (shape, finiteness, orders, memory); names it."""


class DivergenceError(EcogsteerError):
    """A simulation overflowed float64 (an unstable loop over a long horizon)."""


class ProblemError(EcogsteerError):
    """Invalid steering problem; the message names the key (and file)."""


class RecordingError(EcogsteerError):
    """A recording that cannot be read or used; the message names the file (and channel)."""


class EstimationError(EcogsteerError):
    """The data cannot be fitted; the message says why (and ``channels`` lists the culprits)."""

    def __init__(self, message: str, channels=()):
        super().__init__(message)
        self.channels = tuple(int(c) for c in channels)


class SelectionError(EcogsteerError):
    """No pre-ictal or ictal model can be selected; the message says why."""


class PipelineError(EcogsteerError):
    """Invalid pipeline file; the message names the key (and file)."""


class DatasetError(EcogsteerError):
    """A registered dataset that cannot be found, downloaded or verified; the message names the file."""


class OutputError(EcogsteerError):
    """An output folder, file or Rerun stream that cannot be written (locked, read-only, full, unreachable)."""


class LimitError(EcogsteerError):
    """A request larger than this machine can hold; the message gives the estimate."""


class ControlError(EcogsteerError):
    """An invalid network-control request (names the argument), or a metric that cannot be computed."""


class WorkerError(EcogsteerError):
    """A worker process (local or Dask) died while it fitted a recording's windows (killed by a signal such
    as SIGKILL, the out-of-memory killer, a lost Dask worker); the message names the recording and how."""
