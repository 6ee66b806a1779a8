"""Steering problems: the validated in-memory form and the TOML/JSON file contract.

The file format is fixed by ``contracts.md`` (``ecogsteer steer PROBLEM``)::

    horizon = 150
    memory = "full"            # or an integer J
    method = "min-energy"      # or "qp"
    [network]  alpha, A, B
    [target]   alpha, A
    [state]    x0, xd
    [constraints]  u_max, u_tilde_max, x_max, objective   (all optional)
    tolerance = 1e-8           # optional: relative tolerance of the verified final error
    sfreq = 400.0              # optional: sampling rate in Hz (horizons and e-folding times in seconds)
    units = "uV"               # optional: unit of x0, xd (and of x, u): "V", "mV" or "uV" (ecogsteer.units)
    arrays = "p.npz"           # optional: any of the arrays above in an .npz beside the file, as
                               # members "network.A", "state.x0", ... (written so above 16 channels)

Every error names the offending key and the file.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .fractional import as_orders
from .model import DTLFON, MemoryLoop, as_matrix, as_memory, as_network
from .._validate import as_sfreq
from ..units import check_units
from ..errors import OutputError, ProblemError
from ..safety import check_input_file, check_numbers, confine, listing, loads_json, loads_toml, read_config_text

__all__ = ["DEFAULT_TOLERANCE", "ARRAY_KEYS", "INLINE_CHANNELS", "ProblemError", "QPConstraints", "SteeringProblem",
           "load_problem", "problem_from_dict", "problem_to_dict", "write_problem", "dumps_toml"]

#: The arrays a problem's ``arrays`` file may hold, as its member names ``section.key``.
ARRAY_KEYS = ("network.alpha", "network.A", "network.B", "target.alpha", "target.A", "state.x0", "state.xd")
#: :func:`write_problem` puts the arrays of problems with more channels than this in an ``.npz`` (text
#: numbers of 128 channels are about 1 MB, and parsing them cost more than the design's verification).
INLINE_CHANNELS = 16
#: Largest uncompressed member of an ``arrays`` file (bytes): A and B of 8192 channels.
MAX_ARRAY_BYTES = 8 * 8192 * 8192

#: Default relative tolerance of ``‖x[T] − x_d‖₂ / max(‖x_d‖₂, ‖x_0‖₂)`` for ``status = "ok"``.
DEFAULT_TOLERANCE = 1e-8


@dataclass(frozen=True)
class QPConstraints:
    """Bounds of the energy-constrained problem (Sec. III-E, errata 7).

    ``u_max`` bounds the applied input ``|u[k]|_inf``; ``u_tilde_max`` the
    paper's ``|ũ[k]|_inf``; ``x_max`` the state ``|x[k]|_inf``.  ``objective``
    is ``"u"`` (energy of the applied input, default) or ``"u_tilde"``.
    """

    u_max: float | None = None
    u_tilde_max: float | None = None
    x_max: float | None = None
    objective: str = "u"

    def __post_init__(self):
        for key in ("u_max", "u_tilde_max", "x_max"):
            v = getattr(self, key)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ProblemError(f"constraints.{key} must be a positive finite number, got {v!r}")
            object.__setattr__(self, key, float(v))
        if self.objective not in ("u", "u_tilde"):
            raise ProblemError(f'constraints.objective must be "u" or "u_tilde", got {self.objective!r}')


@dataclass(frozen=True)
class SteeringProblem:
    """Steer ``N(α, A, B)`` from ``x0`` to ``N(α_d, A_d, B)`` and ``x_d`` in ``horizon`` steps.

    Parameters
    ----------
    network : DTLFON
        The network to steer (or anything :func:`~ecogsteer.core.model.as_network`
        accepts: arrays ``(alpha, A[, B])``, a fitted window, a selected model).
    alpha_d : DTLFON or array_like
        The target: a model (``SteeringProblem(network, target, ...)``; its
        ``B`` is not used, the network's is), or the orders ``α_d`` with
        ``A_d`` given too.
    A_d : array_like, optional
        The target coupling when ``alpha_d`` is the orders.
    x0, xd : array_like, shape (n,)
        Initial and desired final states, in the problem's :attr:`units`.
    horizon : int
        ``T``: inputs ``u[0] … u[T−1]``.
    memory, method, constraints, name
        See ``docs/contracts.md``.
    tolerance : float
        Relative tolerance on the verified final error
        ``‖x[T] − x_d‖₂ / max(‖x_d‖₂, ‖x_0‖₂)`` for a status of ``"ok"``.
    sfreq : float, optional
        Sampling rate (Hz): horizons and e-folding times in seconds.
    units : str, optional
        Unit of the states ``x0``, ``xd`` (and of ``x``, ``u`` of the result):
        ``"V"``, ``"mV"`` or ``"uV"`` (:mod:`ecogsteer.units`); None: unstated.

    Examples
    --------
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5, 0.5], [[-0.5, 0.1], [0.0, -0.4]])
    >>> target = DTLFON([0.3, 0.4], [[-0.2, 0.0], [0.1, -0.3]])
    >>> SteeringProblem(net, target, x0=[1.0, 0.0], xd=[0.0, 0.0], horizon=20)
    SteeringProblem(name='steering', n=2, p=2, horizon=20, memory='full', method='min-energy', units=None)
    """

    network: DTLFON
    alpha_d: np.ndarray
    A_d: np.ndarray | None = None
    x0: np.ndarray = None  # type: ignore[assignment]
    xd: np.ndarray = None  # type: ignore[assignment]
    horizon: int = None  # type: ignore[assignment]
    memory: int | None = None
    method: str = "min-energy"
    constraints: QPConstraints = field(default_factory=QPConstraints)
    name: str = "steering"
    tolerance: float = DEFAULT_TOLERANCE
    sfreq: float | None = None
    units: str | None = None

    def __post_init__(self):
        try:
            network = as_network(self.network, name="network")
        except ValueError as exc:
            raise ProblemError(f"network: {exc}") from None
        object.__setattr__(self, "network", network)
        if isinstance(self.alpha_d, (DTLFON, MemoryLoop)) or hasattr(self.alpha_d, "to_model"):
            target = as_network(self.alpha_d, self.A_d, name="target")
            object.__setattr__(self, "alpha_d", target.alpha)
            object.__setattr__(self, "A_d", target.A)
        for key in ("A_d", "x0", "xd", "horizon"):
            if getattr(self, key) is None:
                where = "target.A" if key == "A_d" else f"state.{key}" if key in ("x0", "xd") else key
                raise ProblemError(f"{where} is missing (give the target as a model, or alpha_d and A_d)"
                                   if key == "A_d" else f"{where} is missing")
        if self.units is not None:
            try:
                object.__setattr__(self, "units", check_units(self.units, "units"))
            except (TypeError, ValueError) as exc:
                raise ProblemError(str(exc)) from None
        n = self.network.n
        v = self.tolerance
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                or not math.isfinite(v) or v <= 0:
            raise ProblemError(f"tolerance must be a positive finite number, got {v!r}")
        object.__setattr__(self, "tolerance", float(v))
        object.__setattr__(self, "sfreq", as_sfreq(self.sfreq, error=ProblemError, optional=True))
        if self.tolerance >= 1:
            raise ProblemError(f"tolerance is relative and must be below 1, got {self.tolerance!r}")
        try:
            alpha_d = as_orders(self.alpha_d, "target.alpha")
        except ValueError as exc:
            raise ProblemError(str(exc)) from None
        if alpha_d.size != n:
            raise ProblemError(f"target.alpha has {alpha_d.size} entries, network.alpha has {n}")
        A_d = _matrix(self.A_d, "target.A", (n, n))
        x0 = _vector(self.x0, "state.x0", n)
        xd = _vector(self.xd, "state.xd", n)
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) or self.horizon < 1:
            raise ProblemError(f"horizon must be a positive integer, got {self.horizon!r}")
        try:
            memory = as_memory(self.memory)
        except ValueError as exc:
            raise ProblemError(str(exc)) from None
        if self.method not in ("min-energy", "qp"):
            raise ProblemError(f'method must be "min-energy" or "qp", got {self.method!r}')
        for k, v in (("alpha_d", alpha_d), ("A_d", A_d), ("x0", x0), ("xd", xd)):
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        object.__setattr__(self, "horizon", int(self.horizon))
        object.__setattr__(self, "memory", memory)

    @property
    def target(self) -> DTLFON:
        """The target network ``N(α_d, A_d, B)``."""
        return DTLFON(self.alpha_d, self.A_d, self.network.B)

    def __repr__(self) -> str:
        mem = "full" if self.memory is None else self.memory
        return (f"SteeringProblem(name={self.name!r}, n={self.network.n}, p={self.network.p}, "
                f"horizon={self.horizon}, memory={mem!r}, method={self.method!r}, units={self.units!r})")


def _matrix(value, key, shape):
    try:
        return as_matrix(value, key, shape)
    except ValueError as exc:
        raise ProblemError(str(exc)) from None


def _vector(value, key, n):
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError(f"{key} must be a list of {n} numbers") from None
    if v.shape != (n,):
        raise ProblemError(f"{key} must have {n} entries, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ProblemError(f"{key} contains non-finite values")
    return v


def _section(d, key, where):
    sec = d.get(key)
    if sec is None:
        raise ProblemError(f"missing section [{key}]{where}")
    if not isinstance(sec, dict):
        raise ProblemError(f"[{key}] must be a table{where}")
    return sec


def _get(sec, key, prefix, where):
    if key not in sec:
        raise ProblemError(f"missing key {prefix}.{key}{where}")
    return sec[key]


def problem_from_dict(d: dict, source: str | None = None, name: str = "steering") -> SteeringProblem:
    """Build a :class:`SteeringProblem` from the contract's dictionary form."""
    where = f" in {source}" if source else ""
    if not isinstance(d, dict):
        raise ProblemError(f"the problem must be a table of keys{where}")
    known = {"horizon", "memory", "method", "network", "target", "state", "constraints", "name", "tolerance",
             "sfreq", "units"}
    if "arrays" in d:
        raise ProblemError(f"arrays names a file beside the problem file: use load_problem on the file{where}")
    unknown = sorted(set(d) - known)
    if unknown:
        raise ProblemError(f"unknown key(s) {listing(unknown)}{where}")
    net = _section(d, "network", where)
    tgt = _section(d, "target", where)
    st = _section(d, "state", where)
    cons = d.get("constraints", {})
    if not isinstance(cons, dict):
        raise ProblemError(f"[constraints] must be a table{where}")
    unknown_c = sorted(set(cons) - {"u_max", "u_tilde_max", "x_max", "objective"})
    if unknown_c:
        raise ProblemError(f"unknown key(s) constraints.{', constraints.'.join(unknown_c)}{where}")
    for key, sec, allowed in (("network", net, {"alpha", "A", "B"}), ("target", tgt, {"alpha", "A"}),
                              ("state", st, {"x0", "xd"})):
        extra = sorted(set(sec) - allowed)
        if extra:
            raise ProblemError(f"unknown key(s) {', '.join(key + '.' + e for e in extra)}{where}")
    if "horizon" not in d:
        raise ProblemError(f"missing key horizon{where}")
    # the file contract takes numbers only: no "0.5" strings, no true/false as orders or entries
    for key, sec, names in (("network", net, ("alpha", "A", "B")), ("target", tgt, ("alpha", "A")),
                            ("state", st, ("x0", "xd"))):
        for k in names:
            if k in sec:
                try:
                    check_numbers(sec[k], f"{key}.{k}", ProblemError)
                except ProblemError as exc:
                    raise ProblemError(f"{exc}{where}") from None
    if "name" in d and not isinstance(d["name"], str):
        raise ProblemError(f"name must be a string, got {type(d['name']).__name__}{where}")
    try:
        alpha = as_orders(_get(net, "alpha", "network", where), "network.alpha")
    except (ValueError, TypeError) as exc:
        raise ProblemError(f"{exc}{where}") from None
    n = alpha.size
    try:
        A = _matrix(_get(net, "A", "network", where), "network.A", (n, n))
        B = _matrix(net["B"], "network.B", (n, None)) if "B" in net else np.eye(n)
    except ProblemError as exc:
        msg = str(exc)
        raise ProblemError(msg if msg.endswith(where) else f"{msg}{where}") from None
    try:
        return SteeringProblem(
            network=DTLFON(alpha, A, B),
            alpha_d=_get(tgt, "alpha", "target", where),
            A_d=_get(tgt, "A", "target", where),
            x0=_get(st, "x0", "state", where),
            xd=_get(st, "xd", "state", where),
            horizon=d["horizon"],
            memory=d.get("memory", "full"),
            method=d.get("method", "min-energy"),
            constraints=QPConstraints(**cons),
            name=str(d.get("name", name)),
            tolerance=d.get("tolerance", DEFAULT_TOLERANCE),
            sfreq=d.get("sfreq"),
            units=d.get("units"),
        )
    except ProblemError as exc:
        raise ProblemError(f"{exc}{where}") from None
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"{exc}{where}") from None


def load_problem(path) -> SteeringProblem:
    """Read a steering problem from a ``.toml`` or ``.json`` file (contract format).

    Examples
    --------
    >>> import os, tempfile
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5], [[-0.2]])
    >>> path = write_problem(os.path.join(tempfile.mkdtemp(), "p.toml"),
    ...                      SteeringProblem(net, net, x0=[1.0], xd=[0.0], horizon=5, units="uV"))
    >>> load_problem(path)
    SteeringProblem(name='steering', n=1, p=1, horizon=5, memory='full', method='min-energy', units='uV')
    """
    path = Path(path)
    suffix = path.suffix.lower()
    text = read_config_text(path, "problem file", ProblemError)
    if suffix == ".toml":
        d = loads_toml(text, str(path), ProblemError)
    elif suffix == ".json":
        d = loads_json(text, str(path), ProblemError)  # duplicate keys and NaN refused, as TOML does
    else:
        raise ProblemError(f"{path}: unsupported problem format {suffix!r} (use .toml or .json)")
    if isinstance(d, dict) and "arrays" in d:
        d = _with_arrays(d, path)
    return problem_from_dict(d, source=str(path), name=path.stem)


def _arrays_path(value, path: Path) -> Path:
    """The ``arrays`` file of problem ``path``: a relative name inside the problem's folder."""
    if not isinstance(value, str) or not value.strip():
        raise ProblemError(f'arrays must be the name of an .npz file beside the problem, got {value!r} in {path}')
    rel = Path(value)
    if rel.suffix.lower() != ".npz":
        raise ProblemError(f"arrays = {value!r} in {path}: the arrays file must be an .npz")
    folder = path.parent
    try:
        confine(folder, rel)
    except OutputError:
        raise ProblemError(f"arrays = {value!r} in {path}: the arrays file must lie in the problem's folder "
                           f"{folder} (no absolute path, '..' or link out of it)") from None
    return folder / rel


def _with_arrays(d: dict, path: Path) -> dict:
    """``d`` with the members of its ``arrays`` file put in their sections (each key given once)."""
    import zipfile

    npz = check_input_file(_arrays_path(d["arrays"], path), f"arrays file of {path.name}", ProblemError)
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items() if k != "arrays"}
    try:
        with zipfile.ZipFile(npz) as zf:
            members = zf.infolist()
            for info in members:
                key = info.filename.removesuffix(".npy")
                if key not in ARRAY_KEYS or not info.filename.endswith(".npy"):
                    raise ProblemError(f"{npz}: unknown member {info.filename!r} (expected {listing(ARRAY_KEYS)}, "
                                       "each as .npy)")
                if info.file_size > MAX_ARRAY_BYTES:
                    raise ProblemError(f"{npz}: member {key} is {info.file_size} bytes uncompressed, more than "
                                       f"the {MAX_ARRAY_BYTES} an array of a problem can be")
            with np.load(npz, allow_pickle=False) as arrays:
                for key in arrays.files:
                    section, name = key.split(".")
                    sec = d.setdefault(section, {})
                    if not isinstance(sec, dict):
                        continue  # [section] is not a table: problem_from_dict says so
                    if name in sec:
                        raise ProblemError(f"{key} is given twice: in {path} and in {npz.name} (give it once)")
                    a = arrays[key]
                    if a.dtype.kind not in "iuf":
                        raise ProblemError(f"{npz}: {key} must hold real numbers, got an array of dtype {a.dtype}")
                    sec[name] = a
    except (zipfile.BadZipFile, EOFError) as exc:
        raise ProblemError(f"{npz}: not a readable .npz archive ({exc})") from None
    except ValueError as exc:  # a member that is no .npy array, or one of objects (pickles are refused)
        raise ProblemError(f"{npz}: cannot be read as arrays: {exc}") from None
    except OSError as exc:
        raise ProblemError(f"{npz} cannot be read: {exc.strerror or exc}") from None
    return d


def _arrays_of(problem: SteeringProblem) -> dict:
    """The problem's arrays by their names in the contract, :data:`ARRAY_KEYS` (``"network.A"`` …)."""
    net = problem.network
    return dict(zip(ARRAY_KEYS, (net.alpha, net.A, net.B, problem.alpha_d, problem.A_d, problem.x0, problem.xd)))


def problem_to_dict(problem: SteeringProblem, arrays: bool = True) -> dict:
    """The contract's dictionary form of a problem (inverse of :func:`problem_from_dict`).

    ``arrays=False`` leaves out :data:`ARRAY_KEYS` (and the sections they
    leave empty): the form of a file whose arrays are in an ``.npz``.
    """
    c = problem.constraints
    cons = {k: getattr(c, k) for k in ("u_max", "u_tilde_max", "x_max") if getattr(c, k) is not None}
    if cons or c.objective != "u":
        cons["objective"] = c.objective
    d = {
        "name": problem.name,
        "horizon": problem.horizon,
        "memory": "full" if problem.memory is None else problem.memory,
        "method": problem.method,
    }
    if arrays:
        for key, a in _arrays_of(problem).items():
            section, name = key.split(".")
            d.setdefault(section, {})[name] = a.tolist()
    if problem.tolerance != DEFAULT_TOLERANCE:
        d["tolerance"] = problem.tolerance
    if problem.sfreq is not None:
        d["sfreq"] = problem.sfreq
    if problem.units is not None:
        d["units"] = problem.units
    if cons:
        d["constraints"] = cons
    return d


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(d: dict) -> str:
    """Write a dictionary of scalars, lists and one level of tables as TOML."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def write_problem(path, problem: SteeringProblem, *, arrays="auto") -> Path:
    """Write a problem file (``.toml`` or ``.json``) that ``ecogsteer steer`` accepts; atomic.

    Parameters
    ----------
    path : str or Path
    problem : SteeringProblem
    arrays : {"auto", True, False}
        Write the arrays (orders, A, B, x0, xd) into ``<path stem>.npz`` beside
        the file, named by its ``arrays`` key (``True``), inline as text
        (``False``), or so above :data:`INLINE_CHANNELS` channels (``"auto"``).
        The ``.npz`` is written first, then the file that names it.

    Returns
    -------
    Path
        The problem file.

    Examples
    --------
    >>> import os, tempfile
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5, 0.5], [[-0.2, 0.1], [0.0, -0.3]])
    >>> path = write_problem(os.path.join(tempfile.mkdtemp(), "p.toml"),
    ...                      SteeringProblem(net, net, x0=[1.0, 0.0], xd=[0.0, 0.0], horizon=5), arrays=True)
    >>> print(path.read_text().splitlines()[1]);  sorted(os.listdir(path.parent))
    arrays = "p.npz"
    ['p.npz', 'p.toml']
    >>> load_problem(path).network.A.tolist()
    [[-0.2, 0.1], [0.0, -0.3]]
    """
    path = Path(path)
    if arrays not in ("auto", True, False):
        raise ProblemError(f'arrays must be "auto", True or False, got {arrays!r}')
    if path.suffix.lower() not in (".json", ".toml"):
        raise ProblemError(f"{path}: unsupported problem format (use .toml or .json)")
    separate = arrays is True or (arrays == "auto" and problem.network.n > INLINE_CHANNELS)
    d = problem_to_dict(problem, arrays=not separate)
    if separate:
        from ..atomic import atomic_savez

        npz = path.with_suffix(".npz")
        atomic_savez(npz, **_arrays_of(problem))
        d = {"name": d.pop("name"), "arrays": npz.name, **d}
    text = json.dumps(d, indent=2) if path.suffix.lower() == ".json" else dumps_toml(d)
    from ..atomic import atomic_write_text

    return atomic_write_text(path, text)
