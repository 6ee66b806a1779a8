"""Atomic output: nothing half-written on failure, result sets published as a unit.

Every file ecogsteer writes goes through these helpers: the content is written
to a temporary file (a unique name) in the destination folder and moved into
place with ``os.replace``, which is atomic on POSIX file systems.

A command's outputs form a *result set* (:class:`ResultSet`): they are
written into a hidden staging folder inside the output folder and published
together — the old ``manifest.json`` is removed, the staged files are renamed
into place, the files of the previous set that the new one does not rewrite
are removed, and ``manifest.json`` (every file with its size and SHA-256) is
written last.  A journal in the staging folder makes the publication
restartable: the next command on that folder completes an interrupted one.
Readers check the manifest (:func:`verify_result_set`), so they never take a
mix of two runs for one.

:func:`output_lock` gives one process at a time an output folder (``flock``
on ``DIR/.ecogsteer.lock``, released by the kernel when the process dies); a
second one is refused with one line.
"""

from __future__ import annotations

import datetime
import errno
import hashlib
import json
import logging
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import OutputError

__all__ = ["AtomicFile", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "atomic_savez", "to_jsonable",
           "npy_file", "output_lock", "ResultSet", "verify_result_set", "MANIFEST", "LOCK_NAME"]

log = logging.getLogger("ecogsteer.atomic")

#: The index of a published result set, written last.
MANIFEST = "manifest.json"
#: The lock file of an output folder.
LOCK_NAME = ".ecogsteer.lock"
_STAGING = ".staging-"
_JOURNAL = ".publish.json"
_FORMAT = "ecogsteer result set 1"


def _cause(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on the device"
    if exc.errno == errno.EROFS:
        return "the file system is read-only"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if exc.errno == errno.EFBIG:
        return "the file is larger than allowed (file-size limit)"
    return exc.strerror or str(exc)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + ``os.replace``)."""
    return _atomic_write(path, lambda fh: fh.write(data))


class AtomicFile:
    """A file written piece by piece and published whole.

    The bytes go to a temporary file (a unique hidden name, ``.NAME.*.tmp``)
    beside ``path``; :meth:`commit` renames it into place (``os.replace``),
    :meth:`discard` removes it.  A write that fails (a full disk, a file-size
    limit) removes the temporary file at once, so that it does not keep the
    disk full, and raises :class:`~ecogsteer.errors.OutputError` naming
    ``path`` and the cause.  As a context manager: committed at the end of
    the block, discarded on an exception.
    """

    def __init__(self, path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        except OSError as exc:
            raise self._error(exc) from None
        self.tmp = Path(tmp)
        self.file = os.fdopen(fd, "wb")

    def _error(self, exc: OSError) -> OutputError:
        return OutputError(f"cannot write {self.path}: {_cause(exc)}")

    def write(self, data) -> None:
        try:
            self.file.write(data)
        except OSError as exc:
            self.discard()
            raise self._error(exc) from None

    def commit(self) -> Path:
        try:
            self.file.close()
            os.chmod(self.tmp, 0o666 & ~_umask())  # mkstemp's 0600 would hide the results from collaborators
            os.replace(self.tmp, self.path)
        except OSError as exc:
            self.discard()
            raise self._error(exc) from None
        return self.path

    def discard(self) -> None:
        try:
            self.file.close()
        except OSError:  # the buffered tail could not be written (full disk): it is thrown away anyway
            pass
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> "AtomicFile":
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.commit()
            return False
        self.discard()
        if isinstance(exc, OSError):
            raise self._error(exc) from None
        return False


def _atomic_write(path, write) -> Path:
    """``write(fh)`` into a temporary file beside ``path``, then ``os.replace`` it into place."""
    with AtomicFile(path) as f:
        write(f.file)
    return f.path


def atomic_write_text(path, text) -> Path:
    """Write ``text`` (a string, or an iterable of strings written one after the other) atomically, UTF-8."""
    if isinstance(text, str):
        return atomic_write_bytes(path, text.encode("utf-8"))

    def write(fh):
        for part in text:
            fh.write(part.encode("utf-8"))

    return _atomic_write(path, write)


def to_jsonable(obj):
    """Convert NumPy scalars/arrays (recursively) to plain JSON types; reject NaN/inf."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        if not np.isfinite(v):
            raise ValueError(f"refusing to write a non-finite number ({v}) to JSON")
        return v
    return obj


def atomic_write_json(path, obj) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n")


def atomic_savez(path, **arrays) -> Path:
    """``np.savez`` to ``path`` atomically.  Object arrays are refused (no pickles)."""
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise TypeError(f"array {k!r} has dtype object; refusing to pickle")
    # straight into the temporary file: no in-memory copy of the archive (1 GB for an hour of 128 channels)
    return _atomic_write(path, lambda fh: _savez(fh, arrays))


def npy_file(a) -> str | None:
    """The ``.npy`` file ``a`` maps as a whole (as :func:`numpy.load` with ``mmap_mode`` opens it), else None."""
    import mmap

    if not (isinstance(a, np.memmap) and isinstance(a.base, mmap.mmap) and a.filename and a.flags.c_contiguous):
        return None
    try:
        with open(a.filename, "rb") as fh:
            read = {(1, 0): np.lib.format.read_array_header_1_0,
                    (2, 0): np.lib.format.read_array_header_2_0}.get(np.lib.format.read_magic(fh))
            if read is None:
                return None
            shape, fortran, dtype = read(fh)
            offset = fh.tell()
    except (OSError, ValueError):
        return None
    return a.filename if (shape == a.shape and not fortran and dtype == a.dtype and offset == a.offset) else None


def _savez(fh, arrays: dict) -> None:
    """:func:`numpy.savez` (the same archive), copying an on-disk array's ``.npy`` file instead of reading it.

    The arrays of a recording longer than memory are memory maps of whole
    ``.npy`` files (``numpy.load(..., mmap_mode="r")``): their bytes go into
    the archive file to file, so that none of them is paged into this process.
    """
    import zipfile

    with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for key, val in arrays.items():
            with zf.open(f"{key}.npy", "w", force_zip64=True) as member:
                src = npy_file(val)
                if src is None:
                    np.lib.format.write_array(member, np.asanyarray(val), allow_pickle=False)
                    continue
                with open(src, "rb") as f_in:
                    shutil.copyfileobj(f_in, member, 8 << 20)


# --------------------------------------------------------------------------- output-folder lock


def _out_error(out, exc: OSError) -> OutputError:
    return OutputError(f"cannot write to the output folder {out}: {_cause(exc)}")


def _holder(fd: int) -> str:
    from .safety import show

    try:
        info = json.loads(os.pread(fd, 4096, 0).decode("utf-8", "replace") or "{}")
        return (f"pid {show(info.get('pid'))}, {show(info.get('command'))[1:-1]}, "
                f"since {show(info.get('since'))[1:-1]}")
    except (OSError, ValueError, AttributeError):
        return "unknown process"


def _make_folder(out: Path) -> bool:
    """Create ``out``; True if it did not exist."""
    existed = os.path.lexists(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"the output folder {out} exists and is not a folder") from None
    except OSError as exc:
        raise _out_error(out, exc) from None
    if not out.is_dir():
        raise OutputError(f"the output folder {out} exists and is not a folder")
    return not existed


@contextmanager
def output_lock(out, command: str = "ecogsteer"):
    """Hold the output folder ``out`` (created if needed) for this process.

    The lock is an exclusive ``flock`` on ``out/.ecogsteer.lock``; the kernel
    releases it when the process ends, however it ends.  A second process is
    refused at once with :class:`~ecogsteer.errors.OutputError` naming the
    holder.  A folder created here and left empty (a failed command) is
    removed again.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with output_lock(pathlib.Path(tempfile.mkdtemp()) / "out", "demo") as out:
    ...     (out / ".ecogsteer.lock").exists()
    True
    """
    import fcntl

    out = Path(out)
    created = _make_folder(out)
    path = out / LOCK_NAME
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    while True:
        try:
            fd = os.open(path, flags, 0o644)
        except OSError as exc:
            raise _out_error(out, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _holder(fd) if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN) else None
            os.close(fd)
            if holder is None:
                raise _out_error(out, exc) from None
            raise OutputError(f"the output folder {out} is in use by another ecogsteer process ({holder}); "
                              "wait for it to finish or write elsewhere") from None
        try:  # the previous holder may have removed the file between our open and flock
            same = os.fstat(fd).st_ino == os.stat(path, follow_symlinks=False).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "command": command,
                                  "since": datetime.datetime.now().isoformat(timespec="seconds")}).encode(), 0)
    except OSError as exc:  # a full disk: nothing of this command may stay, the lock file and folder included
        _release(fd, path, out, created)
        raise _out_error(out, exc) from None
    try:
        yield out
    finally:
        _release(fd, path, out, created)


def _release(fd: int, path: Path, out: Path, created: bool) -> None:
    """Remove the lock file (while still holding it: a waiting opener sees the inode change and retries),
    close it, and remove the folder if this command created it and left it empty."""
    try:
        os.unlink(path)
    except OSError:
        pass
    os.close(fd)
    if created:
        try:
            os.rmdir(out)  # only if empty
        except OSError:
            pass


# --------------------------------------------------------------------------- result sets


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_json(path: Path):
    try:
        with open(path, "rb") as fh:
            return json.loads(fh.read(64 << 20))
    except (OSError, ValueError):
        return None


def _read_manifest(folder: Path) -> dict | None:
    m = _read_json(folder / MANIFEST) if (folder / MANIFEST).is_file() else None
    if not isinstance(m, dict) or m.get("format") != _FORMAT or not isinstance(m.get("files"), dict):
        return None
    return m


def _confined(out: Path, rel: str) -> Path | None:
    from .safety import confine

    try:
        return confine(out, rel)
    except OutputError:
        return None


def _prune(out: Path, folder: Path) -> None:
    """Remove empty folders from ``folder`` up to (not including) ``out``."""
    root = os.path.realpath(out)
    while os.path.realpath(folder) != root and str(folder).startswith(str(out)):
        try:
            folder.rmdir()
        except OSError:
            return
        folder = folder.parent


def _roll_forward(out: Path, staging: Path, journal: dict) -> None:
    """Publish a committed staging folder (again, after an interruption: every step is idempotent)."""
    files = journal["files"]
    (out / MANIFEST).unlink(missing_ok=True)
    for rel in files:
        src, dest = staging / rel, _confined(out, rel)
        if dest is None:
            raise OutputError(f"refusing to publish {rel}: it lies outside the output folder {out}")
        if os.path.lexists(src):
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dest)
    for rel, entry in journal.get("replaces", {}).items():
        dest = _confined(out, rel)
        if rel in files or dest is None or dest.is_symlink() or not dest.is_file():
            continue
        try:  # only a file that is still the one the previous set wrote
            if dest.stat().st_size == entry.get("size") and _sha256(dest) == entry.get("sha256"):
                dest.unlink()
                _prune(out, dest.parent)
        except (OSError, AttributeError):
            pass
    manifest = {"format": _FORMAT, "command": journal.get("command"), "ecogsteer": journal.get("ecogsteer"),
                "published": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "files": files}
    atomic_write_json(out / MANIFEST, manifest)
    shutil.rmtree(staging, ignore_errors=True)


def recover(out) -> None:
    """Under the output lock: finish interrupted publications, remove stale staging and temporary files."""
    out = Path(out)
    for d in sorted(out.glob(_STAGING + "*")):
        if d.is_symlink() or not d.is_dir():
            continue
        journal = _read_json(d / _JOURNAL)
        if isinstance(journal, dict) and isinstance(journal.get("files"), dict):
            log.warning("completing the publication of an interrupted result set in %s", out)
            _roll_forward(out, d, journal)
        else:
            shutil.rmtree(d, ignore_errors=True)
    stale = [*out.glob(".*.tmp"), *out.glob(".*.partial"), *out.glob(".simulated-*_raw.fif")]
    cache = out / ".cache"
    if cache.is_dir() and not cache.is_symlink():
        stale += list(cache.rglob(".*.tmp"))
    for f in stale:
        if f.is_file() and not f.is_symlink():
            f.unlink(missing_ok=True)


class ResultSet:
    """The outputs of one command, staged and then published as a unit.

    Use inside :func:`output_lock`::

        with output_lock(out, "steer"), ResultSet(out, "steer") as rs:
            write_steering(rs.staging, result)     # files go to the staging folder
        # published here: all the new files, and manifest.json, or (on error) none

    On an exception the staging folder is removed and the previous set stays
    as it was.

    Attributes
    ----------
    staging : Path
        Hidden folder inside ``out`` where the files are written.
    published : list of str
        Paths (relative to ``out``) of the published files, after the block.
    """

    def __init__(self, out, command: str):
        self.out = Path(out)
        self.command = command
        self.staging: Path | None = None
        self.published: list[str] = []
        self._committed = False

    def __enter__(self) -> "ResultSet":
        recover(self.out)
        try:
            self.staging = Path(tempfile.mkdtemp(prefix=_STAGING, dir=self.out))
        except OSError as exc:
            raise _out_error(self.out, exc) from None
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self.publish()
            except BaseException:
                self.discard()
                raise
        else:
            self.discard()
        return False

    @contextmanager
    def scratch(self, prefix: str):
        """A new hidden folder in the staging folder for working files, removed when the block ends.

        Hidden (its name starts with ``prefix``, which must start with a dot),
        so it is never part of the published set, whatever the block does.
        """
        if not prefix.startswith("."):
            raise ValueError(f"scratch: prefix must start with '.', got {prefix!r}")
        try:
            folder = Path(tempfile.mkdtemp(prefix=prefix, dir=self.staging))
        except OSError as exc:
            raise _out_error(self.out, exc) from None
        try:
            yield folder
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def discard(self) -> None:
        """Remove the staging folder, unless the set was committed (then the next command completes it)."""
        if self.staging is not None and not self._committed:
            shutil.rmtree(self.staging, ignore_errors=True)

    def staged(self) -> list[str]:
        """Relative paths of the staged files (hidden names, e.g. leftover temporaries, are not part of the set)."""
        out = []
        for p in sorted(self.staging.rglob("*")):
            rel = p.relative_to(self.staging)
            if p.is_file() and not any(part.startswith(".") for part in rel.parts):
                out.append(rel.as_posix())
        return out

    def publish(self) -> list[str]:
        from . import __version__

        files = {}
        for rel in self.staged():
            dest = _confined(self.out, rel)
            if dest is None:
                raise OutputError(f"refusing to publish {rel}: it lies outside the output folder {self.out}")
            if dest.is_dir() and not dest.is_symlink():
                raise OutputError(f"cannot publish {dest}: a folder of that name is in the way")
            for parent in dest.relative_to(self.out).parents:
                q = self.out / parent
                if parent != Path(".") and os.path.lexists(q) and not q.is_dir():
                    raise OutputError(f"cannot publish {dest}: {q} is a file, not a folder")
            src = self.staging / rel
            files[rel] = {"size": src.stat().st_size, "sha256": _sha256(src)}
        old = _read_manifest(self.out)
        journal = {"command": self.command, "ecogsteer": __version__, "files": files,
                   "replaces": old["files"] if old else {}}
        atomic_write_json(self.staging / _JOURNAL, journal)  # committed: from here on it rolls forward
        self._committed = True
        _roll_forward(self.out, self.staging, journal)
        self.published = list(files)
        return self.published


def verify_result_set(folder, names) -> None:
    """Check that the files ``names`` in ``folder`` are the ones its result set recorded.

    The manifest is looked for in ``folder`` and its parent (a run keeps one
    problem per sub-folder).  Folders written without a result set (e.g. by
    :func:`ecogsteer.io.results.write_steering` called directly) pass.

    Raises
    ------
    OutputError
        A file is missing from the manifest or differs from it (a mix of two
        runs), or a publication was interrupted and not completed yet.
    """
    folder = Path(folder)
    for base in (folder, folder.parent):
        manifest = _read_manifest(base)
        if manifest is not None:
            break
    else:
        for base in (folder, folder.parent):
            if any((d / _JOURNAL).is_file() for d in base.glob(_STAGING + "*")):
                raise OutputError(f"{folder} holds a result set whose publication was interrupted; run the "
                                  "command again (it completes the publication first)")
        return
    prefix = folder.relative_to(base)
    for name in names:
        rel = (prefix / name).as_posix()
        entry = manifest["files"].get(rel)
        path = folder / name
        if entry is None:
            raise OutputError(f"{path} is not part of the result set recorded in {base / MANIFEST} "
                              "(left from an earlier run?)")
        try:
            ok = path.stat().st_size == entry.get("size") and _sha256(path) == entry.get("sha256")
        except OSError:
            ok = False
        if not ok:
            raise OutputError(f"{path} differs from the result set recorded in {base / MANIFEST} "
                              "(changed since, or mixed with another run)")
