"""Guards at the edges of ecogsteer: hostile names, files, sizes and messages.

The checks every reader, writer and the command line share, in one place:

- :func:`check_name`, :func:`safe_name`, :func:`confine` — names that become
  path components, and paths kept inside an output folder;
- :func:`check_input_file`, :func:`read_config_text` — input files must be
  regular files (a FIFO or a device is refused, never opened blocking);
- :func:`loads_json`, :func:`loads_toml`, :func:`check_document` — strict
  parsing of problem and pipeline files (duplicate keys, NaN/infinity,
  nesting depth, integers beyond 64 bits);
- :func:`check_numbers`, :func:`check_bool` — values that must be numbers
  (never strings or booleans) or booleans (never strings);
- :func:`available_memory`, :func:`check_memory`, :func:`steering_memory` —
  size estimates made *before* allocating, refused with the estimate;
- :func:`shorten`, :func:`escape_controls`, :func:`terminal_line`,
  :func:`show`, :func:`listing` — bounded, terminal-safe messages.

Examples
--------
>>> check_name("pre_to_ictal", "[[steer]] name")
'pre_to_ictal'
>>> safe_name("..sub:01")
'sub_01'
>>> escape_controls("a\\x1b[31mb")
'a\\\\x1b[31mb'
"""

from __future__ import annotations

import json
import math
import os
import reprlib
import stat
import tomllib
from pathlib import Path

from .errors import EcogsteerError, LimitError, OutputError

__all__ = ["MAX_MESSAGE", "check_name", "safe_name", "confine", "check_input_file", "read_config_text",
           "loads_json", "loads_toml", "check_document", "check_numbers", "check_bool", "available_memory",
           "check_memory", "format_bytes", "steering_memory", "window_memory", "shorten", "escape_controls", "terminal_line",
           "show", "listing"]

#: Longest message the command line prints (characters).
MAX_MESSAGE = 600
#: Longest name that becomes a folder.
MAX_NAME = 100
#: Largest problem or pipeline file read (bytes).
MAX_CONFIG_BYTES = 64 << 20
#: Deepest nesting of tables and arrays in a problem or pipeline file.
MAX_DEPTH = 32
_INT64 = 1 << 63

# Names the result sets use themselves (a folder of that name would collide with the file).
_RESERVED = {"manifest.json", "run.json", "report.html", "report.pdf", "recording.rrd", "steering.npz",
             "summary.json", "estimates.npz", "windows.csv", "estimation.json", "simulated_raw.fif"}
_FORBIDDEN = set('/\\<>:"|?*')


# --------------------------------------------------------------------------- messages

# C0, DEL, C1 and the bidirectional overrides: never sent raw to a terminal.
_CONTROLS = {c: (f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}")
             for c in [*range(0x20), *range(0x7F, 0xA0), *range(0x202A, 0x202F), *range(0x2066, 0x206A)]}
_CONTROLS.update({0x0A: "\\n", 0x0D: "\\r", 0x09: "\\t"})
_CONTROL_TABLE = str.maketrans(_CONTROLS)


def escape_controls(text: str) -> str:
    """``text`` with control characters (ESC, newlines, C1, bidi overrides) written as escapes."""
    return str(text).translate(_CONTROL_TABLE)


def shorten(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text`` cut to ``limit`` characters, saying how much was left out."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}… ({len(text) - limit} more characters)"


def terminal_line(text: str, limit: int = MAX_MESSAGE) -> str:
    """One safe terminal line: control characters escaped, at most ``limit`` characters (plus a note)."""
    return shorten(escape_controls(text), limit)


_REPR = reprlib.Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlist, _REPR.maxdict, _REPR.maxlevel = 60, 60, 6, 6, 3


def show(value) -> str:
    """A short ``repr`` of a user value for a message (bounded, also for huge integers)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 200:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"
    try:
        return escape_controls(_REPR.repr(value))
    except (ValueError, RecursionError):
        return f"a {type(value).__name__}"


def listing(items, limit: int = 10) -> str:
    """``a, b, c … and 7 more``: a bounded, comma-separated listing."""
    items = [str(i) for i in items]
    shown = ", ".join(shorten(i, 60) for i in items[:limit])
    return shown + (f" … and {len(items) - limit} more" if len(items) > limit else "")


# --------------------------------------------------------------------------- names and paths


def _name_problem(value: str) -> str | None:
    if not value:
        return "it is empty"
    if len(value) > MAX_NAME:
        return f"it is longer than {MAX_NAME} characters"
    if value.translate(_CONTROL_TABLE) != value:
        return "it contains control characters"
    if set(value) & _FORBIDDEN or "\0" in value:
        return "it contains a path separator or one of < > : \" | ? *"
    if value.startswith("."):
        return "it starts with '.'"
    if value != value.strip():
        return "it starts or ends with white space"
    if value.lower() in _RESERVED:
        return "it is the name of an output file"
    return None


def check_name(value, what: str, err=EcogsteerError) -> str:
    """Validate a user name that becomes a folder name under an output folder.

    A plain name: a non-empty string of at most 100 characters, without path
    separators, control characters or ``< > : " | ? *``, not starting with
    ``.`` (no ``..``, no hidden folders) and not the name of an output file.

    Raises
    ------
    err
        Naming ``what`` and the offending value.
    """
    if not isinstance(value, str):
        raise err(f"{what} must be a string, got {show(value)}")
    problem = _name_problem(value)
    if problem:
        raise err(f"{what} must be a plain folder name, got {show(value)}: {problem}")
    return value


def safe_name(text, default: str = "recording") -> str:
    """A plain folder name derived from arbitrary text (e.g. a file name): the reverse of refusing.

    Forbidden characters become ``_``; leading dots and white space are
    dropped; the result is cut to 100 characters; ``default`` if nothing is left.
    """
    s = "".join("_" if (c in _FORBIDDEN or ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0) else c for c in str(text))
    s = s.strip().lstrip(".").strip()[:MAX_NAME].strip()
    return s if s and _name_problem(s) is None else default


def confine(root, *parts) -> Path:
    """``root / parts…``, refused unless it stays inside ``root`` once links and ``..`` are resolved.

    Raises
    ------
    OutputError
        The path leaves ``root`` (an absolute part, ``..``, or a symbolic link
        that points elsewhere).
    """
    root = Path(root)
    path = root.joinpath(*[str(p) for p in parts])
    base = os.path.realpath(root)
    real = os.path.realpath(path)
    if os.path.commonpath([base, real]) != base:
        raise OutputError(f"refusing to write {path}: it lies outside the output folder {root} "
                          "(an absolute path, '..' or a link out of the folder)")
    return path


# --------------------------------------------------------------------------- input files

def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def check_input_file(path, what: str, err=EcogsteerError, *, allow_dir: bool = False) -> Path:
    """Refuse a missing input, a folder (unless ``allow_dir``), a FIFO or a device, with one line."""
    p = Path(path)
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        raise err(f"{what} not found: {p}") from None
    except OSError as exc:
        raise err(f"{what} {p} cannot be opened: {exc.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        if allow_dir:
            return p
        raise err(f"{what} {p} is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise err(f"{what} {p} is {_kind(st.st_mode)}, not a regular file; refusing to read it")
    return p


def read_regular_bytes(path, what: str, err=EcogsteerError, *, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; opened without blocking (O_NONBLOCK)."""
    p = check_input_file(path, what, err)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise err(f"{what} {p} cannot be opened: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):  # replaced between the checks
            raise err(f"{what} {p} is {_kind(st.st_mode)}, not a regular file; refusing to read it")
        if st.st_size > max_bytes:
            raise err(f"{what} {p} is {format_bytes(st.st_size)}, more than the {format_bytes(max_bytes)} "
                      "such a file can be")
        try:
            data = fh.read(max_bytes + 1)
        except OSError as exc:
            raise err(f"{what} {p} cannot be read: {exc.strerror}") from None
    if len(data) > max_bytes:
        raise err(f"{what} {p} is larger than {format_bytes(max_bytes)}")
    return data


def read_config_text(path, what: str, err=EcogsteerError, *, max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """UTF-8 text of a problem or pipeline file (regular file, bounded size)."""
    data = read_regular_bytes(path, what, err, max_bytes=max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise err(f"{path}: not UTF-8 text (byte {exc.start})") from None


# --------------------------------------------------------------------------- strict parsing


class _Duplicate(Exception):
    pass


def _no_duplicates(pairs):
    d = {}
    for k, v in pairs:
        if k in d:
            raise _Duplicate(k)
        d[k] = v
    return d


def loads_json(text: str, source: str, err=EcogsteerError):
    """Parse JSON strictly: duplicate keys, ``NaN``/``Infinity`` (named by their key) and excessive nesting are errors."""
    try:
        doc = json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_reject_constant)
    except _Duplicate as exc:
        raise err(f"{source}: duplicate key {show(exc.args[0])} (each key may appear once)") from None
    except RecursionError:
        raise err(f"{source}: malformed JSON: nested too deeply (more than {MAX_DEPTH} levels allowed)") from None
    except ValueError as exc:  # JSONDecodeError, NaN/Infinity, integers beyond the digit limit
        raise err(f"{source}: malformed JSON: {shorten(str(exc), 200)}") from None
    check_document(doc, source, err)
    return doc


class _Constant(float):
    """A JSON ``NaN``/``Infinity``/``-Infinity``, kept until :func:`check_document` names its key (as written)."""

    def __new__(cls, text: str):
        value = super().__new__(cls, float(text))
        value.text = text
        return value


def _reject_constant(name):
    # not refused here: the document check that follows names the key the constant stands at
    return _Constant(name)


def loads_toml(text: str, source: str, err=EcogsteerError) -> dict:
    """Parse TOML (duplicate keys are already errors there) and check it like :func:`check_document`."""
    try:
        doc = tomllib.loads(text)
    except RecursionError:
        raise err(f"{source}: malformed TOML: nested too deeply (more than {MAX_DEPTH} levels allowed)") from None
    except ValueError as exc:  # TOMLDecodeError, integers beyond the digit limit
        raise err(f"{source}: malformed TOML: {shorten(str(exc), 200)}") from None
    check_document(doc, source, err)
    return doc


def _key_path(path) -> str:
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else str(k))
    return escape_controls(shorten(out or "(top level)", 120))


def check_document(doc, source: str, err=EcogsteerError, max_depth: int = MAX_DEPTH) -> None:
    """Refuse values no problem or pipeline key accepts, wherever they are.

    Nesting deeper than ``max_depth``, integers outside the 64-bit range and
    non-finite floats (TOML's ``nan``/``inf``, JSON's ``1e400``) are errors
    naming the key.  The walk is iterative (no recursion limit).
    """
    stack = [(doc, ())]
    while stack:
        value, path = stack.pop()
        if len(path) > max_depth:
            raise err(f"{source}: {_key_path(path[:max_depth])}: nested more than {max_depth} levels deep")
        if isinstance(value, dict):
            stack.extend((v, path + (k,)) for k, v in value.items())
        elif isinstance(value, list):
            if len(path) < max_depth and _finite_floats(value):
                continue  # a row of finite floats (most of a problem file): nothing to refuse in it
            stack.extend((v, path + (i,)) for i, v in enumerate(value))
        elif isinstance(value, bool):
            continue
        elif isinstance(value, int):
            if not -_INT64 <= value < _INT64:
                raise err(f"{source}: {_key_path(path)}: {show(value)} is out of range (beyond 64 bits)")
        elif isinstance(value, float) and not math.isfinite(value):
            raise err(f"{source}: {_key_path(path)}: {getattr(value, 'text', value)} is not a finite number")


def _finite_floats(values: list) -> bool:
    """Whether every item of ``values`` is a finite ``float`` (a quick test; False means "look closer").

    ``math.fsum`` of finite floats is finite or raises OverflowError; an
    infinity or NaN among them makes it non-finite (or raises ValueError).
    """
    if not values or set(map(type, values)) != {float}:
        return False
    try:
        return math.isfinite(math.fsum(values))
    except (OverflowError, ValueError):
        return False


def check_numbers(value, key: str, err=EcogsteerError) -> None:
    """Refuse strings, booleans and other non-numbers anywhere inside a (nested) list of numbers."""
    import numpy as np  # here: the command line reports a missing file before NumPy loads

    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, (list, tuple)):
            if v and set(map(type, v)) <= {float, int}:
                continue  # plain numbers (``type`` is exact: a bool is not an int here)
            stack.extend(reversed(v))  # report the first offender
        elif isinstance(v, np.ndarray):
            if v.dtype.kind not in "iuf":
                raise err(f"{key} must hold numbers, got an array of dtype {v.dtype}")
        elif isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise err(f"{key} must hold numbers only, got {show(v)}")


def check_bool(value, key: str, err=EcogsteerError) -> bool:
    """Refuse anything but ``true``/``false`` (``"no"`` is a string, not false)."""
    import numpy as np

    if not isinstance(value, (bool, np.bool_)):
        raise err(f"{key} must be true or false, got {show(value)}")
    return bool(value)


# --------------------------------------------------------------------------- sizes


def format_bytes(n: float) -> str:
    """``1.5 GiB``-style sizes."""
    n = float(n)
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"  # pragma: no cover


def _read_int(path: str) -> int | None:
    try:
        with open(path) as fh:
            text = fh.read().strip()
        return None if text == "max" else int(text)
    except (OSError, ValueError):
        return None


def available_memory() -> int | None:
    """Memory this process can still allocate (bytes): MemAvailable, capped by a cgroup limit; None if unknown."""
    avail = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    limit, used = _read_int("/sys/fs/cgroup/memory.max"), _read_int("/sys/fs/cgroup/memory.current")
    if limit is not None and used is not None:
        avail = max(limit - used, 0) if avail is None else min(avail, max(limit - used, 0))
    return avail


def check_memory(nbytes: float, what: str, err=LimitError) -> None:
    """Refuse ``what`` when its estimated memory ``nbytes`` exceeds what is available (one line with both)."""
    avail = available_memory()
    if avail is None:
        avail = 1 << 50  # unknown: refuse only the absurd
    if nbytes > avail:
        raise err(f"{what} would need about {format_bytes(nbytes)} of memory, more than the "
                  f"{format_bytes(avail)} available; refusing before allocating it")


def steering_memory(n: int, p: int, horizon: int, method: str = "min-energy") -> int:
    """Estimated peak memory (bytes) of :func:`ecogsteer.core.design.steer` for ``n`` states, ``p`` inputs, ``T`` steps.

    The transition and impulse blocks ``(T, n, n)``, ``(T, n, p)`` and the
    trajectories dominate: ``8 T (4 n² + 4 n p + 16 n + 200)`` bytes, which
    bounds the peaks measured with ``tracemalloc`` (toy n = 3: 25.8 MB at
    T = 16000; HUP64 n = 6: 16.5 MB at T = 4000; n = 15: 46 MB at T = 4000).
    The QP (issue 21) never forms a ``(T p) × (T p)`` matrix: its condensed form keeps the impulse
    blocks, the terminal rows and their working copies, and on the matrix-free path the FFT spectra of
    the blocks (together at most ``12 T n p`` numbers), plus the dense working set of state bounds,
    which :mod:`ecogsteer.core.qp` caps at ``2²⁵`` numbers (256 MiB; beyond it the matrix-free
    solver runs).  Measured peaks (``VmHWM``, whole ``steer``) at n = p = 128, T = 1000 with both bounds:
    see ``benchmarks/results.md``, issue 21.  The lifted Clarabel forms (truncated memory, bounds on
    ``ũ``, networks that grow by more than 1e16) can need more.
    """
    T, n, p = int(horizon), int(n), int(p)
    total = 8 * T * (4 * n * n + 4 * n * p + 16 * n + 200)
    if method == "qp":
        total += 8 * 12 * T * n * p + 8 * (1 << 25)
    return int(total)


def window_memory(samples: int, n: int) -> int:
    """Estimated peak memory (bytes) of fitting one window of ``samples`` × ``n`` channels.

    ``8 K (16 n + 200)`` bounds the peaks of :func:`ecogsteer.estimation.window.fit_window` measured with
    ``tracemalloc`` (profile, full memory: 40.5 MB at K = 20000, n = 4; 170 MB at K = 80000, n = 4;
    43 MB at K = 20000, n = 16; the wavelet estimator needs less).
    """
    return int(8 * int(samples) * (16 * int(n) + 200))
