"""Reading intracranial recordings into a small, privacy-safe :class:`Recording`.

Formats (all through MNE-Python, see :data:`SUPPORTED_EXTENSIONS`):

- EDF / BDF (``mne.io.read_raw_edf`` / ``read_raw_bdf``), BrainVision ``.vhdr``
  and FIF, read lazily (only the requested slice is read from disk);
- BIDS iEEG: a BIDS root folder holding one ``*_ieeg.*`` recording, or such a
  file inside a BIDS tree (``mne_bids.read_raw_bids``).  A ``*_ieeg.edf`` (or
  other) file with ``*_channels.tsv`` / ``*_events.tsv`` of the same prefix next
  to it, outside a full BIDS tree, gets the same treatment;
- MATLAB ``.mat`` with ``evData`` (channels × samples) and ``Fs``, v5 (SciPy)
  and v7.3 (HDF5, h5py; such arrays are stored transposed), and the NeuroVista
  layout: one variable ``Seizure`` (samples × channels) without a sampling rate,
  which then must be given as ``sfreq=``.  Values are taken as µV (scaled by
  1e-6 to volts) unless ``scale=`` says otherwise;
- the R ``.rda`` ``Epoch`` object of the EZFragility package (xarray table
  channels × samples, ``metaData$samplingRate``, time labels in seconds relative
  to the seizure onset).  Values are taken as nV (scaled by 1e-9) unless
  ``scale=`` says otherwise; the time-zero label gives the onset.

Channel names carrying the Nihon Kohden ``POL `` prefix are stripped.  BIDS
``channels.tsv`` gives the channel types (EKG/ECG → ``ecg``) and the bad
channels (``status == "bad"``); ``events.tsv`` rows whose ``trial_type`` or
``value`` contains "onset" or "offset" (case-insensitive) give the seizure
onset and offset.  Formats that cannot store channel types (EDF, BDF,
BrainVision, ``.mat``, ``.rda``) without a ``channels.tsv`` have their
channels typed ECoG, except EKG/ECG/EOG/EMG-named ones.

Privacy: unless ``keep_identifiers=True`` the MNE measurement info is
anonymised right after reading (``raw.anonymize()``, then ``subject_info``,
``experimenter``, ``device_info``, ``helium_info``, ``description`` and the
project fields are cleared); :meth:`Recording.info_summary` and ``repr`` show
only the file name, rates, channel names, bad channels and seizure marks.
Nothing from a header or ``participants.tsv`` is logged.
"""

from __future__ import annotations

import difflib
import logging
import os
import re
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ..preprocessing.preprocess import detect_bad_channels_chunked
from .._validate import as_sfreq
from ..errors import RecordingError
from ..safety import check_input_file, check_memory, listing, read_regular_bytes, show

__all__ = ["RecordingError", "Recording", "read_recording", "SUPPORTED_EXTENSIONS", "DATA_CHANNEL_TYPES"]

logger = logging.getLogger(__name__)

#: File extensions :func:`read_recording` understands (a BIDS root folder works too).
SUPPORTED_EXTENSIONS = (".edf", ".bdf", ".vhdr", ".fif", ".fif.gz", ".mat", ".rda", ".rdata")

_BIDS_DATA_EXTENSIONS = (".edf", ".bdf", ".vhdr", ".fif")
_ONSET_SOURCES = ("annotation", "bids_events", "user", None)
_BIDS_TYPES = {
    "ECOG": "ecog", "SEEG": "seeg", "DBS": "dbs", "EEG": "eeg", "ECG": "ecg", "EKG": "ecg",
    "EOG": "eog", "VEOG": "eog", "HEOG": "eog", "EMG": "emg", "MISC": "misc", "TRIG": "stim",
    "RESP": "resp", "TEMP": "temperature", "GSR": "gsr", "REF": "misc", "PD": "misc",
}
_NAME_TYPES = ((re.compile(r"^(EKG|ECG)", re.I), "ecg"), (re.compile(r"^EOG", re.I), "eog"),
               (re.compile(r"^EMG", re.I), "emg"),
               # auxiliary inputs, triggers, monitors and unnamed slots that files type as EEG/ECoG
               (re.compile(r"^DC\d+$", re.I), "misc"),
               (re.compile(r"^(TRIG|TRIGGER|STI|STIM|STATUS|EVENT|MARK|MARKER|PHOTIC|PHO)\d*$", re.I), "stim"),
               (re.compile(r"^(SPO2|PULSE|OSAT|PLETH|RESP|THOR|ABD)\d*$|^(PR|HR)$", re.I), "misc"),
               (re.compile(r"^(N/?A|EMPTY|NONE|UNUSED|-+|\s*)$", re.I), "misc"))
#: Why :data:`_NAME_TYPES` re-typed a channel, for ``channels.csv``.
_NAME_REASONS = {"ecg": "electrocardiogram (EKG/ECG by name)", "eog": "electro-oculogram (by name)",
                 "emg": "electromyogram (by name)", "stim": "trigger or event channel (by name)",
                 "misc": "auxiliary, monitor or empty channel (DC input, SpO2/pulse, N/A … by name)"}
_NK_PREFIX = re.compile(r"^POL\s+")
_DEFAULT_SCALE = {"mat": 1e-6, "mat-v7.3": 1e-6, "rda": 1e-9}
#: Samples per chunk when a whole recording is scanned for bad channels.
_SCAN_CHUNK_SECONDS = 60.0
#: MNE channel types that :meth:`Recording.from_raw` uses by default (intracranial and scalp EEG).
DATA_CHANNEL_TYPES = ("ecog", "seeg", "eeg")
_FIFF_UNIT_V = 107  # mne.io.constants.FIFF.FIFF_UNIT_V


def _read_ahead(read, ranges):
    """``read(a, b)`` for each ``(a, b)`` of ``ranges``, in order; the next one is read in a thread
    while the caller uses the current one (at most three chunks in memory: the one the caller
    still holds, the one handed over and the one being read)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1, thread_name_prefix="ecogsteer-scan") as ex:
        pending = None
        for a, b in ranges:
            nxt = ex.submit(read, a, b)
            if pending is not None:
                yield pending.result()
            pending = nxt
        if pending is not None:
            yield pending.result()


# --------------------------------------------------------------------------- Recording


@dataclass(frozen=True, eq=False, repr=False)
class Recording:
    """A recording opened for analysis: which channels, which rate, which seizure marks.

    Attributes
    ----------
    raw : mne.io.BaseRaw
        The MNE object (may be unloaded: data stay on disk).
    path : str
        The file (or BIDS root) that was read.
    format : str
        ``"edf"``, ``"bdf"``, ``"brainvision"``, ``"fif"``, ``"bids"``, ``"mat"``,
        ``"mat-v7.3"``, ``"rda"``, or ``"mne"`` for an ``mne.io.Raw`` given in memory
        (:meth:`from_raw`; ``path`` is then its file, or ``"mne.io.Raw"``).
    sfreq : float
        Sampling rate (Hz).
    channels : tuple of str
        The channels in use, in order (the columns of :meth:`get_data`).
    bad_channels : dict
        Excluded channels, ``name -> reason`` (e.g. ``"channels.tsv: bad"``,
        ``"flat: …"``, ``"non-finite: 12 samples"``, ``"extreme: …"``).
    onset, offset : float or None
        Seizure onset/offset in seconds from the first sample.
    onset_source : str or None
        ``"annotation"``, ``"bids_events"``, ``"user"`` or None.
    duration : float
        ``n_samples / sfreq`` (s).
    n_samples : int
    channel_types : tuple of str
        MNE types of :attr:`channels`.
    sidecars : tuple of str
        Names of the BIDS sidecar files used.
    soz_channels : tuple of str
        Channels labelled as seizure-onset zone (SOZ), among the file's
        channels: from the ``.rda`` ``metaData$sozNames``, a ``channels.tsv``
        SOZ column or ``status_description``, or the user (``soz=``).
    soz_source : str or None
        ``"rda:sozNames"``, ``"channels.tsv"``, ``"user"`` or None.
    warnings : tuple of str
        What the reader accepted with a warning and every result of this
        recording carries (without the file name); today a truncated EDF/BDF:
        ``"truncated: the header promises 120 records (120 s), the file holds
        39 complete records (39 s); only those are read"``.

    Examples
    --------
    A recording is opened by :func:`read_recording` (a file) or
    :meth:`Recording.from_raw` (an ``mne.io.Raw``):

    >>> import mne
    >>> raw = mne.io.RawArray(np.zeros((2, 1000)), mne.create_info(["G1", "G2"], 500.0, "ecog"), verbose="error")
    >>> Recording.from_raw(raw)
    Recording(file='mne.io.Raw', format='mne', sfreq=500, n_channels=2, n_samples=1000, duration=2, n_bad=0, onset=None, offset=None, onset_source=None)
    """

    raw: object
    path: str
    format: str
    sfreq: float
    channels: tuple
    bad_channels: dict
    onset: float | None = None
    offset: float | None = None
    onset_source: str | None = None
    channel_types: tuple = ()
    sidecars: tuple = ()
    soz_channels: tuple = ()
    soz_source: str | None = None
    warnings: tuple = ()
    n_samples: int = field(init=False)
    duration: float = field(init=False)
    _picks: tuple = field(init=False, repr=False)

    def __post_init__(self):
        raw = self.raw
        name = Path(self.path).name
        chans = tuple(str(c) for c in self.channels)
        if not chans:
            raise RecordingError(f"{name}: no channels selected")
        missing = [c for c in chans if c not in raw.ch_names]
        if missing:
            raise RecordingError(f"{name}: channels {listing(missing)} are not in the recording")
        if len(set(chans)) != len(chans):
            raise RecordingError(f"{name}: duplicate channel names in {chans}")
        if abs(float(self.sfreq) - raw.info["sfreq"]) > 1e-9 * raw.info["sfreq"]:
            raise RecordingError(f"{name}: sfreq {self.sfreq} differs from the data's {raw.info['sfreq']}")
        if self.onset_source not in _ONSET_SOURCES:
            raise RecordingError(f"{name}: onset_source must be one of {_ONSET_SOURCES}, got {self.onset_source!r}")
        types = dict(zip(raw.ch_names, raw.get_channel_types()))
        object.__setattr__(self, "channels", chans)
        object.__setattr__(self, "sfreq", float(self.sfreq))
        object.__setattr__(self, "bad_channels", {str(k): str(v) for k, v in self.bad_channels.items()})
        object.__setattr__(self, "channel_types", tuple(types[c] for c in chans))
        object.__setattr__(self, "sidecars", tuple(self.sidecars))
        soz = tuple(str(c) for c in self.soz_channels)
        unknown = [c for c in soz if c not in raw.ch_names]
        if unknown:
            raise RecordingError(f"{name}: seizure-onset-zone channels {unknown} are not in the recording")
        object.__setattr__(self, "soz_channels", soz)
        object.__setattr__(self, "warnings", tuple(str(w) for w in self.warnings))
        object.__setattr__(self, "n_samples", int(raw.n_times))
        object.__setattr__(self, "duration", float(raw.n_times / self.sfreq))
        # integer picks: a channel may be named like an MNE channel type
        object.__setattr__(self, "_picks", tuple(raw.ch_names.index(c) for c in chans))

    @property
    def name(self) -> str:
        """The file name, without its folders."""
        return Path(self.path).name

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @classmethod
    def from_raw(cls, raw, *, channels: Sequence[str] | None = None,
                 channel_types: Sequence[str] | None = DATA_CHANNEL_TYPES, n_channels: int | None = None,
                 onset: float | None = None, offset: float | None = None,
                 onset_description=None, offset_description=None,
                 soz: Sequence[str] | None = None, detect_bads: bool = False) -> "Recording":
        """A :class:`Recording` of an MNE ``Raw`` object already in memory (or on disk).

        Honours what the ``Raw`` says about itself:

        - ``raw.info["bads"]`` are excluded (reason ``"info['bads']"``);
        - only data channels of ``channel_types`` are used (default ECoG,
          sEEG and EEG); ECG/EOG/EMG/stim/misc channels are dropped, and so are
          EEG-typed channels *named* like EKG/ECG/EOG/EMG (EDF files type every
          channel EEG);
        - the seizure onset and offset come from ``raw.annotations``: with
          ``onset_description`` (a string or a list of them, matched without
          regard to case) the earliest annotation of that description is the
          onset; otherwise a description containing "onset" is an onset and
          one containing "offset" an offset ("seizure"/"sz" alone: an onset,
          with its duration the offset).  ``offset_description`` likewise;
        - the sampling rate is ``raw.info["sfreq"]``; the data channels must be
          stored in volts (MNE's unit for EEG, ECoG and sEEG), which is the unit
          of :meth:`get_data` (see :mod:`ecogsteer.units`).

        The ``Raw`` is used as it is: neither copied nor anonymised
        (:meth:`info_summary` and ``repr`` show no identifiers either way).

        Parameters
        ----------
        raw : mne.io.BaseRaw
        channels, channel_types, n_channels, onset, offset, soz, detect_bads
            As for :func:`read_recording` (``onset``/``offset`` override the
            annotations).
        onset_description, offset_description : str or sequence of str, optional
            The annotation description(s) that mean seizure onset / offset.

        Returns
        -------
        Recording

        Raises
        ------
        TypeError
            ``raw`` is not an MNE Raw object.
        RecordingError
            No channel left, an unknown channel, a channel not in volts, or no
            annotation of ``onset_description``.

        Examples
        --------
        >>> import mne, numpy as np
        >>> info = mne.create_info(["G1", "G2", "G3", "EKG"], 100.0, ["ecog", "ecog", "ecog", "ecg"])
        >>> raw = mne.io.RawArray(np.zeros((4, 500)), info, verbose="error")
        >>> raw.info["bads"] = ["G2"]
        >>> _ = raw.set_annotations(mne.Annotations([2.0], [0.0], ["SZ EVENT"]))
        >>> rec = Recording.from_raw(raw, onset_description="sz event")
        >>> rec.channels, rec.bad_channels, rec.onset, rec.onset_source
        (('G1', 'G3'), {'G2': "info['bads']"}, 2.0, 'annotation')
        """
        import mne

        if not isinstance(raw, mne.io.BaseRaw):
            raise TypeError(f"Recording.from_raw needs an mne.io.Raw object, got {type(raw).__name__}")
        path = raw.filenames[0] if raw.filenames and raw.filenames[0] else "mne.io.Raw"
        path = str(path)
        bads = {b: "info['bads']" for b in raw.info["bads"]}
        types = _effective_types(raw)
        chans = _select_channels(path, raw, bads, channels, channel_types, n_channels, types=types)
        not_volts = [c for c in chans if raw.info["chs"][raw.ch_names.index(c)]["unit"] != _FIFF_UNIT_V]
        if not_volts:
            raise _err(path, f"channels {listing(not_volts)} are not stored in volts (info['chs'][i]['unit']); "
                       "ecogsteer takes data channels in volts (ecogsteer.units)")
        duration = raw.n_times / raw.info["sfreq"]
        f_on, f_off = _marks_from_annotations(raw, onset_description, offset_description)
        if onset_description is not None and f_on is None:
            found = sorted({str(d) for d in raw.annotations.description})
            raise _err(path, f"no annotation described {onset_description!r} (onset_description); "
                       f"descriptions: {listing(found) or 'none'}")
        inside = [t if t is not None and 0 <= t <= duration else None for t in (f_on, f_off)]
        if inside != [f_on, f_off]:
            logger.warning("%s: seizure marks outside the recording are ignored", Path(path).name)
            f_on, f_off = inside
        source = "annotation" if f_on is not None or f_off is not None else None
        if onset is not None or offset is not None:
            f_on = _check_mark(path, onset, "onset", duration)
            f_off = _check_mark(path, offset, "offset", duration)
            source = "user"
        if f_on is not None and f_off is not None and f_off <= f_on:
            raise _err(path, f"seizure offset {f_off:g} s is not after the onset {f_on:g} s")
        soz_names, soz_source = (), None
        if soz is not None:
            soz_names = tuple(dict.fromkeys([soz] if isinstance(soz, str) else [str(c) for c in soz]))
            for c in soz_names:
                if c not in raw.ch_names:
                    raise _err(path, f"seizure-onset-zone channel {c!r} is not in the recording"
                               f"{_close_matches(c, raw.ch_names)}")
            soz_source = "user"
        rec = cls(raw, path, "mne", raw.info["sfreq"], tuple(chans), bads, f_on, f_off, source,
                  soz_channels=soz_names, soz_source=soz_source)
        if detect_bads:
            from ..preprocessing.preprocess import Preprocessing

            dropped, _ = Preprocessing().triage(rec.find_bad_channels(), soz_names)
            if dropped:
                rec = rec.exclude(dropped)
        return rec

    def __repr__(self) -> str:
        return (
            f"Recording(file={self.name!r}, format={self.format!r}, sfreq={self.sfreq:g}, "
            f"n_channels={self.n_channels}, n_samples={self.n_samples}, duration={self.duration:g}, "
            f"n_bad={len(self.bad_channels)}, onset={self.onset}, offset={self.offset}, "
            f"onset_source={self.onset_source!r})"
        )

    def _check_slice(self, start, stop) -> tuple[int, int]:
        start = 0 if start is None else int(start)
        stop = self.n_samples if stop is None else int(stop)
        if not 0 <= start < stop <= self.n_samples:
            raise RecordingError(
                f"{self.name}: sample range [{start}, {stop}) is not inside [0, {self.n_samples})"
            )
        return start, stop

    def get_data(self, start: int | None = 0, stop: int | None = None) -> np.ndarray:
        """Samples ``start … stop-1`` of the channels in use, read from disk if needed.

        Returns
        -------
        ndarray of float64, shape (stop - start, n_channels)
            Time-first, in volts (or the unit scale documented for the format).
        """
        start, stop = self._check_slice(start, stop)
        data = self.raw.get_data(picks=list(self._picks), start=start, stop=stop, verbose="error")
        return np.ascontiguousarray(data.T, dtype=np.float64)

    def exclude(self, bad_channels: dict) -> "Recording":
        """A copy without the channels ``bad_channels`` (name -> reason), which are added to the bads."""
        chans = tuple(c for c in self.channels if c not in bad_channels)
        if not chans:
            raise RecordingError(
                f"{self.name}: no channels left after excluding bad channels {dict(bad_channels)}"
            )
        return replace(self, channels=chans, bad_channels={**self.bad_channels, **bad_channels})

    def find_bad_channels(
        self, start: int | None = 0, stop: int | None = None, *, chunk_seconds: float = _SCAN_CHUNK_SECONDS,
        read_ahead: bool = True, **thresholds,
    ) -> dict[str, str]:
        """Flat, non-finite, implausible and extreme channels among :attr:`channels`, over samples ``start … stop-1``.

        The data are read chunk by chunk (``chunk_seconds`` each), never whole
        (``read_ahead``: the next chunk in a thread while the statistics of
        this one are computed; ``False``: one after the other, the reference);
        ``thresholds`` and the rules are those of
        :func:`ecogsteer.preprocessing.preprocess.classify_channels`.
        """
        start, stop = self._check_slice(start, stop)
        step = max(int(round(chunk_seconds * self.sfreq)), 1)
        ranges = [(a, min(a + step, stop)) for a in range(start, stop, step)]
        if read_ahead:  # the next chunk is read while this one's statistics are computed
            chunks = _read_ahead(self.get_data, ranges)
        else:
            chunks = (self.get_data(a, b) for a, b in ranges)
        return detect_bad_channels_chunked(chunks, self.channels, **thresholds)

    def excluded_channels(self) -> dict[str, str]:
        """The file's channels neither used nor bad, ``name -> why`` (their type, and the name rule that set it)."""
        used = set(self.channels) | set(self.bad_channels)
        out = {}
        for name, kind in _effective_types(self.raw).items():
            if name in used:
                continue
            rule = next((k for rx, k in _NAME_TYPES if rx.match(name)), None)
            out[name] = f"type {kind}" + (f": {_NAME_REASONS[kind]}" if rule == kind and kind in _NAME_REASONS else
                                          "" if kind not in DATA_CHANNEL_TYPES else " (not among the types used)")
        return out

    def info_summary(self) -> dict:
        """A JSON-ready summary, safe to log or report: no identifiers, no folders."""
        return {
            "file": self.name,
            "format": self.format,
            "sfreq": self.sfreq,
            "n_channels": self.n_channels,
            "n_samples": self.n_samples,
            "duration": self.duration,
            "channels": list(self.channels),
            "channel_types": list(self.channel_types),
            "bad_channels": dict(self.bad_channels),
            "onset": self.onset,
            "offset": self.offset,
            "onset_source": self.onset_source,
            "sidecars": list(self.sidecars),
            "soz_channels": list(self.soz_channels),
            "soz_source": self.soz_source,
            "excluded_channels": self.excluded_channels(),
            "warnings": list(self.warnings),
        }


# --------------------------------------------------------------------------- helpers


def _err(path, msg) -> RecordingError:
    return RecordingError(f"{Path(path).name}: {msg}")


def _extension(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".fif.gz"):
        return ".fif.gz"
    return path.suffix.lower()


def _bids_prefix(path: Path) -> str | None:
    """``sub-01_..._run-1`` for ``sub-01_..._run-1_ieeg.edf`` (None if not a BIDS-style name)."""
    m = re.match(r"^(.+)_(ieeg|eeg)\.", path.name)
    return m.group(1) if m else None


def _in_bids_tree(path: Path) -> bool:
    """A ``*_ieeg.*`` file in ``<root>/sub-*/[ses-*/]ieeg/`` with ``<root>/dataset_description.json``."""
    if _bids_prefix(path) is None or path.parent.name not in ("ieeg", "eeg"):
        return False
    for parent in path.parents:
        if parent.name.startswith("sub-"):
            return (parent.parent / "dataset_description.json").is_file()
    return False


def _find_bids_recording(root: Path) -> Path:
    found = sorted(
        p for p in root.glob("sub-*/**/*_ieeg.*")
        if _extension(p) in _BIDS_DATA_EXTENSIONS and p.parent.name == "ieeg"
    )
    if not found:
        raise _err(root, "no sub-*/…/ieeg/*_ieeg.{edf,bdf,vhdr,fif} recording in this BIDS folder")
    if len(found) > 1:
        listing = ", ".join(str(p.relative_to(root)) for p in found[:10])
        raise _err(root, f"holds {len(found)} iEEG recordings; pass one of them: {listing}")
    return found[0]


def _read_tsv(path: Path):
    import pandas as pd

    try:
        # keep_default_na=False keeps a channel literally named "N/A"
        return pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False)
    except Exception as exc:  # pandas raises several types
        raise _err(path, f"cannot read this TSV file ({type(exc).__name__})") from None


def _strip_nk_prefix(raw) -> None:
    """Rename ``POL G1`` → ``G1`` (Nihon Kohden), unless that would duplicate a name."""
    names = raw.ch_names
    mapping = {}
    taken = set(names)
    for n in names:
        new = _NK_PREFIX.sub("", n)
        if new != n and new and new not in taken:
            mapping[n] = new
            taken.add(new)
    if mapping:
        raw.rename_channels(mapping, verbose="error")


def _apply_channels_tsv(raw, tsv: Path) -> dict[str, str]:
    """Align names with ``channels.tsv``, set its types, return its bad channels with reasons."""
    df = _read_tsv(tsv)
    if "name" not in df.columns:
        raise _err(tsv, f"has no 'name' column (columns: {list(df.columns)})")
    names = list(df["name"])
    if names != raw.ch_names:
        if len(names) == len(raw.ch_names) and len(set(names)) == len(names):
            if set(names) == set(raw.ch_names):
                raw.reorder_channels(names)
            else:  # BIDS: the rows follow the data file's channel order
                mapping = {o: n for o, n in zip(raw.ch_names, names) if o != n}
                logger.info("%s: %d channels renamed after channels.tsv", tsv.name, len(mapping))
                raw.rename_channels(mapping, verbose="error")
        else:
            logger.warning(
                "%s lists %d channels, the data file %d; only the matching names are used",
                tsv.name, len(names), len(raw.ch_names),
            )
    rows = {n: r for n, r in zip(df["name"], df.to_dict("records")) if n in raw.ch_names}
    if "type" in df.columns:
        types = {n: _BIDS_TYPES.get(r["type"].strip().upper(), "misc") for n, r in rows.items()}
        raw.set_channel_types(types, on_unit_change="ignore", verbose="error")
    bads = {}
    if "status" in df.columns:
        for n, r in rows.items():
            if r["status"].strip().lower() == "bad":
                desc = r.get("status_description", "").strip()
                bads[n] = "channels.tsv: bad" + (f" ({desc})" if desc and desc.lower() != "n/a" else "")
    return bads


#: ``channels.tsv`` columns that label the seizure-onset zone (not BIDS-standard, but in use).
_SOZ_COLUMNS = ("soz", "is_soz", "seizure_onset_zone", "onset_zone", "sz_onset")
_SOZ_TRUE = {"1", "true", "yes", "y", "soz", "t"}
_SOZ_DESCRIPTION = re.compile(r"\bsoz\b|seizure[ -]onset[ -]zone|\bonset zone\b", re.I)


def _soz_from_channels_tsv(tsv: Path, ch_names) -> list[str]:
    """Seizure-onset-zone channels named by ``channels.tsv``: a SOZ column or ``status_description``.

    A column named one of :data:`_SOZ_COLUMNS` (any case) with a true value
    (``1``, ``true``, ``yes``, ``soz``), or a ``status_description`` that
    says "SOZ" / "seizure onset zone" marks a channel.
    """
    df = _read_tsv(tsv)
    if "name" not in df.columns:
        return []
    cols = {c.lower(): c for c in df.columns}
    flags = np.zeros(len(df), bool)
    for key in _SOZ_COLUMNS:
        if key in cols:
            flags |= df[cols[key]].str.strip().str.lower().isin(_SOZ_TRUE).to_numpy()
    if "status_description" in cols:
        flags |= df[cols["status_description"]].map(lambda v: bool(_SOZ_DESCRIPTION.search(str(v)))).to_numpy()
    return [n for n, f in zip(df["name"], flags) if f and n in ch_names]


def _soz_from_rda(obj, names) -> list[str]:
    """``metaData$sozNames`` (or ``rowData$soz``) of an EZFragility ``Epoch``, among ``names``."""
    meta = getattr(obj, "metaData", None)
    soz = []
    if meta is not None and hasattr(meta, "columns") and "sozNames" in meta.columns:
        soz = [str(v) for v in meta["sozNames"] if str(v) not in ("", "nan", "NA")]
    rows = getattr(obj, "rowData", None)
    if not soz and rows is not None and hasattr(rows, "columns") and "soz" in rows.columns \
            and len(rows) == len(names):
        soz = [c for c, f in zip(names, rows["soz"]) if bool(f)]
    return list(dict.fromkeys(c for c in soz if c in names))


def _seizure_marks(onsets, durations, descriptions) -> tuple[float | None, float | None]:
    """Earliest onset mark and the first offset mark after it.

    A description containing "offset" is an offset, one containing "onset" an
    onset; "seizure" (or "sz") alone is an onset and, with a positive duration,
    also gives the offset ``onset + duration``.
    """
    on, off = [], []
    for t, d, desc in zip(onsets, durations, descriptions):
        s = str(desc).lower()
        t, d = float(t), float(d)
        if "offset" in s:
            off.append(t)
        elif "onset" in s:
            on.append(t)
        elif re.search(r"seizure|\bsz\b", s):
            on.append(t)
            if np.isfinite(d) and d > 0:
                off.append(t + d)
    onset = min(on) if on else None
    later = [t for t in off if onset is None or t > onset]
    return onset, (min(later) if later else None)


def _marks_from_events_tsv(tsv: Path):
    import pandas as pd

    df = _read_tsv(tsv)
    if "onset" not in df.columns:
        raise _err(tsv, f"has no 'onset' column (columns: {list(df.columns)})")
    desc = [
        " ".join(str(r.get(c, "")) for c in ("trial_type", "value") if str(r.get(c, "")).lower() != "n/a")
        for r in df.to_dict("records")
    ]
    try:
        onsets = pd.to_numeric(df["onset"]).to_numpy(float)
        durations = (
            pd.to_numeric(df["duration"].replace({"n/a": "0", "": "0"})).to_numpy(float)
            if "duration" in df.columns else np.zeros(len(df))
        )
    except ValueError:
        raise _err(tsv, "has non-numeric onset/duration values") from None
    return _seizure_marks(onsets, durations, desc)


def _marks_from_annotations(raw, onset_description=None, offset_description=None):
    ann = raw.annotations
    if len(ann) == 0:
        return None, None
    # annotation onsets count from meas_date when orig_time is set, else from the first sample
    shift = raw.first_time if ann.orig_time is not None else 0.0
    times = np.asarray(ann.onset, float) - shift
    onset, offset = _seizure_marks(times, ann.duration, ann.description)

    def named(which):
        wanted = {which.lower()} if isinstance(which, str) else {str(w).lower() for w in which}
        hits = [t for t, d in zip(times, ann.description) if str(d).strip().lower() in wanted]
        return hits

    if onset_description is not None:
        hits = named(onset_description)
        onset = float(min(hits)) if hits else None
        if offset is not None and onset is not None and offset <= onset:
            offset = None
    if offset_description is not None:
        hits = [t for t in named(offset_description) if onset is None or t > onset]
        offset = float(min(hits)) if hits else None
    return onset, offset


def _retype_untyped(raw) -> None:
    """Type channels of formats without channel types: ECoG, or ECG/EOG/EMG by name."""
    types = {}
    for n, t in zip(raw.ch_names, raw.get_channel_types()):
        if t != "eeg":
            continue
        types[n] = next((kind for rx, kind in _NAME_TYPES if rx.match(n)), "ecog")
    if types:
        raw.set_channel_types(types, on_unit_change="ignore", verbose="error")


def _anonymize(raw) -> None:
    """Remove identifiers from ``raw.info`` (MNE's anonymize plus the fields it only shifts)."""
    raw.anonymize(verbose="error")
    with raw.info._unlock():
        for key in ("subject_info", "experimenter", "device_info", "helium_info", "description",
                    "proj_name", "proj_id"):
            if key in raw.info:
                raw.info[key] = None


def _array_raw(data, names, sfreq):
    import mne

    info = mne.create_info([str(n) for n in names], float(sfreq), "ecog")
    return mne.io.RawArray(data, info, verbose="error")


def _check_sfreq_arg(path, sfreq, file_sfreq):
    if sfreq is None:
        return
    if abs(float(sfreq) - float(file_sfreq)) > 1e-6 * float(file_sfreq):
        raise _err(
            path, f"sfreq={float(sfreq):g} Hz was given but the file's sampling rate is "
            f"{float(file_sfreq):g} Hz: a sampling rate that does not match"
        )


def _positive_sfreq(path, value, what):
    try:
        fs = float(np.asarray(value, dtype=float).squeeze())
    except (TypeError, ValueError):
        raise _err(path, f"{what} is not a number (shape {np.shape(value)})") from None
    return as_sfreq(fs, key=f"{Path(path).name}: {what}", error=RecordingError)


# --------------------------------------------------------------------------- .mat


_ALLOW_HINT = "allow it explicitly (allow_external=True; --allow-external; allow_external = true in [[recordings]])"


def _mat73_variables(path: Path, allow_external: bool = False) -> dict:
    """``name -> shape`` (MATLAB order) or ``"struct"`` of a v7.3 file, without following links out of it."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        for k in f.keys():
            if k.startswith("#"):
                continue
            link = f.get(k, getlink=True)
            if isinstance(link, h5py.ExternalLink) and not allow_external:
                raise _err(path, f"variable {show(k)} is an HDF5 external link to {show(link.filename)}, a file "
                           f"outside this one: refused; {_ALLOW_HINT}")
            try:
                v = f.get(k)
            except (KeyError, OSError):
                v = None
            if v is None:
                raise _err(path, f"variable {show(k)} is a link to nothing (dangling HDF5 link)")
            if isinstance(v, h5py.Dataset):
                if not allow_external and (v.external or v.is_virtual):
                    raise _err(path, f"variable {show(k)} keeps its data in other files (HDF5 external storage or "
                               f"virtual dataset): refused; {_ALLOW_HINT}")
                out[k] = tuple(reversed(v.shape))
            else:
                out[k] = "struct"
    return out


def _mat_numeric(path, found, name):
    """Refuse a struct/cell variable, and one whose float64 copy cannot fit in memory, before loading it."""
    shape = found[name]
    if not isinstance(shape, tuple):
        raise _err(path, f"variable {name} is a MATLAB {shape} (an HDF5 group), not a numeric array")
    if name == "Fs" and int(np.prod(shape, dtype=float)) != 1:
        raise _err(path, f"Fs must be one number, got an array of shape {shape}")
    # read, converted to float64, and copied once into the MNE object
    check_memory(3 * 8 * float(np.prod(shape, dtype=float)), f"{path.name}: variable {name} of shape {shape}")


def _read_mat(path: Path, sfreq, scale, allow_external: bool = False):
    import h5py
    import scipy.io

    v73 = h5py.is_hdf5(path)
    try:
        if v73:
            found = _mat73_variables(path, allow_external)
        else:
            found = {n: (tuple(s) if c not in ("struct", "cell", "object") else c)
                     for n, s, c in scipy.io.whosmat(path)}
    except RecordingError:
        raise
    except Exception as exc:  # not a MAT file, or a damaged one
        raise _err(path, f"cannot be read as a MATLAB file ({type(exc).__name__}: {exc})") from None

    def load(names):
        for n in names:
            _mat_numeric(path, found, n)
        try:
            if v73:
                with h5py.File(path, "r") as f:
                    # MATLAB v7.3 stores arrays column-major: h5py sees the transpose
                    return {n: np.asarray(f[n][()]).T for n in names}
            return scipy.io.loadmat(path, variable_names=names)
        except Exception as exc:  # truncated or damaged data ("could not read bytes", HDF5 read errors)
            raise _err(path, f"cannot be read as a MATLAB file: variable {', '.join(names)} is truncated or "
                       f"damaged ({type(exc).__name__}: {exc})") from None

    listing_ = listing([f"{k} {v}" for k, v in found.items()]) or "none"
    fmt = "mat-v7.3" if v73 else "mat"
    if "evData" in found and "Fs" in found:
        d = load(["evData", "Fs"])
        data, file_fs = np.asarray(d["evData"]), _positive_sfreq(path, d["Fs"], "Fs")
        _check_sfreq_arg(path, sfreq, file_fs)
        if data.ndim != 2:
            raise _err(path, f"evData must be 2-D (channels × samples), got shape {data.shape}")
        if data.shape[0] > data.shape[1]:
            raise _err(path, f"evData has shape {data.shape}: expected channels × samples; is it transposed?")
    elif list(found) == ["Seizure"]:  # NeuroVista layout: samples × channels, no rate
        if sfreq is None:
            raise _err(
                path, "holds only the variable 'Seizure' (samples × channels, NeuroVista layout) and no "
                "sampling rate: pass sfreq= (NeuroVista data are sampled at 400 Hz)"
            )
        file_fs = _positive_sfreq(path, sfreq, "sfreq")
        data = np.asarray(load(["Seizure"])["Seizure"])
        if data.ndim != 2 or data.shape[0] < data.shape[1]:
            raise _err(path, f"Seizure must be 2-D (samples × channels), got shape {data.shape}")
        data = data.T
    else:
        raise _err(path, f"needs the variables 'evData' (channels × samples) and 'Fs'; found: {listing_}")
    if not np.issubdtype(data.dtype, np.number) or np.iscomplexobj(data):
        raise _err(path, f"the signal must be real numbers, got dtype {data.dtype}")
    data = data.astype(np.float64) * scale
    names = [f"ch{i + 1}" for i in range(data.shape[0])]
    return _array_raw(data, names, file_fs), fmt


# --------------------------------------------------------------------------- .rda


def _read_rda(path: Path, sfreq, scale):
    import rdata

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Missing constructor for R class Epoch"
            objs = rdata.conversion.convert(rdata.parser.parse_file(path))
    except Exception as exc:
        raise _err(path, f"cannot be read as an R data file ({type(exc).__name__})") from None
    epochs = {k: v for k, v in objs.items() if hasattr(v, "table") and hasattr(v.table, "coords")}
    if len(epochs) != 1:
        raise _err(
            path, "needs exactly one EZFragility Epoch object (with a channels × samples 'table'); "
            f"found objects: {listing(objs)}"
        )
    obj = next(iter(epochs.values()))
    tab = obj.table
    values = np.asarray(tab.values, dtype=np.float64)
    if values.ndim != 2:
        raise _err(path, f"the Epoch table must be 2-D (channels × samples), got shape {values.shape}")
    dims = list(tab.dims)
    names = [str(c) for c in tab.coords[dims[0]].values] if dims[0] in tab.coords else None
    names = names or [f"ch{i + 1}" for i in range(values.shape[0])]
    meta = getattr(obj, "metaData", None)
    file_fs = None
    if meta is not None and hasattr(meta, "columns") and "samplingRate" in meta.columns:
        file_fs = _positive_sfreq(path, meta["samplingRate"].iloc[0], "metaData$samplingRate")
        _check_sfreq_arg(path, sfreq, file_fs)
    elif sfreq is None:
        raise _err(path, "has no metaData$samplingRate: pass sfreq=")
    fs = file_fs if file_fs is not None else _positive_sfreq(path, sfreq, "sfreq")
    raw = _array_raw(values * scale, names, fs)
    if dims[1] in tab.coords:
        try:
            t_rel = np.array([float(s) for s in tab.coords[dims[1]].values])
        except ValueError:
            t_rel = None
        if t_rel is not None and t_rel.size > 1:
            if not np.allclose(np.diff(t_rel), 1 / fs, rtol=1e-3):
                raise _err(path, f"time labels are not spaced 1/{fs:g} s apart: a sampling rate that does not match")
            if t_rel[0] <= 0 <= t_rel[-1]:
                import mne

                t0 = int(np.argmin(np.abs(t_rel))) / fs
                raw.set_annotations(mne.Annotations([t0], [0.0], ["seizure onset"]))
    missing = []
    meta_soz = meta is not None and hasattr(meta, "columns") and "sozNames" in meta.columns
    if meta_soz:
        missing = [str(v) for v in meta["sozNames"] if str(v) not in names and str(v) not in ("", "nan", "NA")]
    if missing:
        logger.warning("%s: seizure-onset-zone channels %s are not in the table and are ignored", path.name, missing)
    return raw, "rda", _soz_from_rda(obj, names)


# --------------------------------------------------------------------------- header checks


def _edf_fields(path, block: bytes, count: int, width: int, what: str, fmt: str, kind=float) -> list:
    vals = []
    for i in range(count):
        text = block[i * width:(i + 1) * width].decode("ascii", "replace").strip()
        try:
            vals.append(kind(text))
        except ValueError:
            raise _err(path, f"impossible {fmt} header: {what} of signal {i + 1} is {show(text)}, not a number") \
                from None
    return vals


def _check_edf(path: Path, ext: str) -> list[str]:
    """Check an EDF/BDF header against itself and the file size, before MNE reads it.

    Refused (impossible headers): fewer than one signal, a header length that
    does not match the signal count, a record duration that is not > 0,
    samples per record < 1, digital minimum >= maximum, no complete data
    record.  Warned (one line each): a file shorter than its header's record
    count (truncated: only the complete records are read, as MNE does), one
    with bytes beyond it, and an unknown record count (-1).  Returns the
    truncation warning (without the file name) for :attr:`Recording.warnings`.
    """
    fmt = "BDF" if ext == ".bdf" else "EDF"
    bps = 3 if ext == ".bdf" else 2
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(256)
        if len(head) < 256:
            raise _err(path, f"is not an {fmt} file: {size} bytes, fewer than its 256-byte header")
        header_bytes, n_records, ns = (_edf_fields(path, head[a:b], 1, b - a, what, fmt, int)[0] for a, b, what in
                                       ((184, 192, "the header length"), (236, 244, "the record count"),
                                        (252, 256, "the signal count")))
        duration = _edf_fields(path, head[244:252], 1, 8, "the record duration", fmt)[0]
        if ns < 1 or ns > (size - 256) // 256:
            raise _err(path, f"impossible {fmt} header: {ns} signals in a file of {size} bytes")
        if header_bytes != 256 * (ns + 1):
            raise _err(path, f"impossible {fmt} header: a header of {header_bytes} bytes for {ns} signals "
                       f"({256 * (ns + 1)} expected)")
        sig = fh.read(256 * ns)
    if not (np.isfinite(duration) and duration > 0):
        raise _err(path, f"impossible {fmt} header: the record duration is {duration:g} s (must be > 0)")
    labels = [sig[i * 16:(i + 1) * 16].decode("latin-1").strip() for i in range(ns)]
    dmin = _edf_fields(path, sig[ns * 120:ns * 128], ns, 8, "the digital minimum", fmt)
    dmax = _edf_fields(path, sig[ns * 128:ns * 136], ns, 8, "the digital maximum", fmt)
    samples = _edf_fields(path, sig[ns * 216:ns * 224], ns, 8, "samples per record", fmt, int)
    for lab, lo, hi, k in zip(labels, dmin, dmax, samples):
        if k < 1:
            raise _err(path, f"impossible {fmt} header: signal {show(lab)} has {k} samples per record")
        if "annotation" not in lab.lower() and not lo < hi:
            raise _err(path, f"impossible {fmt} header: signal {show(lab)} has digital minimum {lo:g} >= "
                       f"maximum {hi:g}")
    record = sum(samples) * bps
    complete = (size - header_bytes) // record
    if n_records == -1:
        logger.warning("%s: the header's record count is unknown (-1); %d records from the file size",
                       path.name, complete)
    elif n_records < 1:
        raise _err(path, f"impossible {fmt} header: {n_records} data records")
    if complete < 1:
        raise _err(path, f"holds no complete data record ({size} bytes; one record is {record} bytes after a "
                   f"{header_bytes}-byte header): truncated")
    _check_record_times(path, fmt, head, labels, samples, bps, header_bytes, record,
                        min(complete, n_records if n_records > 0 else complete), duration)
    if n_records > complete:
        note = (f"truncated: the header promises {n_records} records ({n_records * duration:g} s), the file holds "
                f"{complete} complete records ({complete * duration:g} s); only those are read")
        logger.warning("%s: %s", path.name, note)
        return [note]
    if n_records != -1 and size > header_bytes + n_records * record:
        logger.warning("%s: %d bytes beyond the header's %d records are ignored", path.name,
                       size - header_bytes - n_records * record, n_records)
    return []


def _record_time(fh, offset: int, width: int) -> float | None:
    """The onset of the first TAL (``+12.5\\x14…``) of an EDF+ annotation signal: the record's start (s)."""
    fh.seek(offset)
    tal = fh.read(width).split(b"\x14", 1)[0]
    try:
        return float(tal.decode("ascii")) if tal[:1] in (b"+", b"-") else None
    except (UnicodeDecodeError, ValueError):
        return None


def _check_record_times(path, fmt, head, labels, samples, bps, header_bytes, record, n, duration) -> None:
    """Refuse an EDF+/BDF+ header whose record duration, hence sampling rate, contradicts the start times
    its annotation signal gives the records (EDF+C: exactly one duration apart; EDF+D: at least).

    Plain EDF has no such times: a record duration that lies there cannot be told from the file, and the
    signal is analysed at the rate the header states."""
    kind = head[192:197]
    idx = next((i for i, lab in enumerate(labels) if lab == "EDF Annotations" or lab == "BDF Annotations"), None)
    if idx is None or n < 2 or kind not in (b"EDF+C", b"EDF+D", b"BDF+C", b"BDF+D"):
        return
    at, width = sum(samples[:idx]) * bps, samples[idx] * bps
    with open(path, "rb") as fh:
        t0 = _record_time(fh, header_bytes + at, width)
        t1 = _record_time(fh, header_bytes + (n - 1) * record + at, width)
    if t0 is None or t1 is None:
        return
    spacing = (t1 - t0) / (n - 1)
    tol = 1e-3 * duration
    if (abs(spacing - duration) > tol) if kind.endswith(b"C") else (spacing < duration - tol):
        data = next((k for i, k in enumerate(samples) if i != idx), samples[0])
        raise _err(path, f"the header's record duration ({duration:g} s, so {data / duration:g} Hz) contradicts "
                   f"the start times of its {n} records in its {fmt}+ annotations ({spacing:g} s apart"
                   + (f", so {data / spacing:g} Hz" if spacing > 0 else "") + "): the header misstates the "
                   "sampling rate")


_BV_BYTES = {"INT_16": 2, "UINT_16": 2, "INT_32": 4, "IEEE_FLOAT_32": 4}


def _inside(folder: Path, target: str) -> bool:
    base = os.path.realpath(folder)
    return os.path.commonpath([base, os.path.realpath(target)]) == base


def _check_vhdr(path: Path, allow_external: bool) -> None:
    """Check a BrainVision header before MNE reads it.

    ``DataFile`` and ``MarkerFile`` must lie in the header's folder (unless
    ``allow_external``); the data file must be a regular file holding at least
    one sample of every channel; ``NumberOfChannels`` must match the channels
    listed (a 400-byte header cannot describe 10⁸ channels) and
    ``SamplingInterval`` must be > 0.
    """
    text = read_regular_bytes(path, "BrainVision header", RecordingError, max_bytes=16 << 20)
    sections: dict[str, dict] = {}
    current = sections.setdefault("", {})
    for line in text.decode("utf-8", "replace").splitlines():
        line = line.strip()
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1].strip().lower(), {})
        elif "=" in line and not line.startswith(";"):
            k, v = line.split("=", 1)
            current[k.strip().lower()] = v.strip()
    common = sections.get("common infos", {})
    listed = sum(1 for k in sections.get("channel infos", {}) if re.fullmatch(r"ch\d+", k))
    try:
        nch = int(common.get("numberofchannels", ""))
        interval = float(common.get("samplinginterval", ""))
    except ValueError:
        raise _err(path, "impossible BrainVision header: NumberOfChannels and SamplingInterval must be numbers, "
                   f"got {show(common.get('numberofchannels'))} and {show(common.get('samplinginterval'))}") from None
    if nch < 1 or nch != listed:
        raise _err(path, f"impossible BrainVision header: NumberOfChannels={nch} but [Channel Infos] lists "
                   f"{listed} channels")
    if not (np.isfinite(interval) and interval > 0):
        raise _err(path, f"impossible BrainVision header: SamplingInterval={interval:g} (must be > 0)")
    for key in ("datafile", "markerfile"):
        name = common.get(key)
        if not name:
            if key == "datafile":
                raise _err(path, "names no DataFile")
            continue
        target = os.path.join(path.parent, name)  # as MNE resolves it
        label = "DataFile" if key == "datafile" else "MarkerFile"
        if not allow_external and not _inside(path.parent, target):
            raise _err(path, f"{label}={show(name)} lies outside the recording's folder: refused; {_ALLOW_HINT}")
        if key == "datafile":
            check_input_file(target, f"{path.name}: DataFile", RecordingError)
    bps = _BV_BYTES.get(sections.get("binary infos", {}).get("binaryformat", "").upper())
    if bps is not None and common.get("dataformat", "BINARY").upper() == "BINARY":
        data_size = os.stat(os.path.join(path.parent, common["datafile"])).st_size
        if data_size < nch * bps:
            raise _err(path, f"its DataFile holds {data_size} bytes, less than one sample of {nch} channels")
        if data_size % (nch * bps):
            logger.warning("%s: the DataFile's last %d bytes are not a whole sample and are ignored", path.name,
                           data_size % (nch * bps))


# --------------------------------------------------------------------------- MNE formats


def _read_mne(path: Path, ext: str, preload: bool, sfreq):
    import mne

    readers = {
        ".edf": ("edf", mne.io.read_raw_edf), ".bdf": ("bdf", mne.io.read_raw_bdf),
        ".vhdr": ("brainvision", mne.io.read_raw_brainvision), ".fif": ("fif", mne.io.read_raw_fif),
        ".fif.gz": ("fif", mne.io.read_raw_fif),
    }
    fmt, reader = readers[ext]
    try:
        raw = reader(path, preload=preload, verbose="error")
    except Exception as exc:
        raise _err(path, f"cannot be read as {fmt.upper()} ({type(exc).__name__}: {exc})") from None
    _check_sfreq_arg(path, sfreq, raw.info["sfreq"])
    if fmt in ("edf", "bdf"):
        _strip_nk_prefix(raw)
    return raw, fmt


def _read_bids(path: Path, preload: bool, sfreq):
    import mne_bids

    bp = mne_bids.get_bids_path_from_fname(path, verbose="error")
    raw = mne_bids.read_raw_bids(
        bp, extra_params={"preload": preload}, on_ch_mismatch="rename", verbose="error"
    )
    _check_sfreq_arg(path, sfreq, raw.info["sfreq"])
    return raw


def _sidecar(path: Path, suffix: str) -> Path | None:
    prefix = _bids_prefix(path)
    if prefix is None:
        return None
    p = path.parent / f"{prefix}_{suffix}.tsv"
    return p if p.is_file() else None


def _load(path: Path, *, sfreq, scale, preload, allow_external=False, onset_description=None,
          offset_description=None):
    """Read ``path``; return (raw, format, file bads, onset, offset, onset source, sidecars, path,
    (onset-zone channels, their source), the reader's warnings)."""
    ext = _extension(path)
    notes: list[str] = []
    if path.is_dir():
        if not (path / "dataset_description.json").is_file():
            raise _err(path, "is a folder but not a BIDS root (no dataset_description.json)")
        path = _find_bids_recording(path)
        ext = _extension(path)
        check_input_file(path, "recording", RecordingError)
    if ext in (".edf", ".bdf"):
        notes += _check_edf(path, ext)
    elif ext == ".vhdr":
        _check_vhdr(path, allow_external)
    if ext not in SUPPORTED_EXTENSIONS:
        raise _err(path, f"unsupported file type {ext or '(none)'!r}; supported: "
                   f"{', '.join(SUPPORTED_EXTENSIONS)} or a BIDS root folder")
    if scale is not None and ext not in (".mat", ".rda", ".rdata"):
        raise _err(path, "scale= applies only to .mat and .rda files (other formats carry their units)")
    bads: dict[str, str] = {}
    sidecars = []
    soz, soz_source = [], None
    if ext == ".mat":
        raw, fmt = _read_mat(path, sfreq, _DEFAULT_SCALE["mat"] if scale is None else float(scale), allow_external)
    elif ext in (".rda", ".rdata"):
        raw, fmt, soz = _read_rda(path, sfreq, _DEFAULT_SCALE["rda"] if scale is None else float(scale))
        soz_source = "rda:sozNames" if soz else None
    else:
        raw = None
        if _in_bids_tree(path):
            try:
                raw, fmt = _read_bids(path, preload, sfreq), "bids"
            except RecordingError:
                raise
            except Exception as exc:
                logger.warning("%s: mne-bids could not read it (%s); reading the file and its sidecars",
                               path.name, type(exc).__name__)
        if raw is None:
            raw, fmt = _read_mne(path, ext, preload, sfreq)
        bads.update({b: "marked bad in the file" for b in raw.info["bads"]})
        chan_tsv = _sidecar(path, "channels")
        if chan_tsv is not None:
            bads.update(_apply_channels_tsv(raw, chan_tsv))
            sidecars.append(chan_tsv.name)
            soz = _soz_from_channels_tsv(chan_tsv, raw.ch_names)
            soz_source = "channels.tsv" if soz else None
        elif fmt in ("edf", "bdf", "brainvision"):
            _retype_untyped(raw)
    if fmt in ("mat", "mat-v7.3", "rda"):
        _retype_untyped(raw)
    raw.info["bads"] = [b for b in raw.ch_names if b in bads]
    onset = offset = source = None
    ev_tsv = _sidecar(path, "events") if fmt not in ("mat", "mat-v7.3", "rda") else None
    if ev_tsv is not None:
        sidecars.append(ev_tsv.name)
        onset, offset = _marks_from_events_tsv(ev_tsv)
        source = "bids_events" if onset is not None or offset is not None else None
    if source is None:
        onset, offset = _marks_from_annotations(raw, onset_description, offset_description)
        source = "annotation" if onset is not None or offset is not None else None
    return raw, fmt, bads, onset, offset, source, tuple(sidecars), path, (tuple(soz), soz_source), tuple(notes)


def _close_matches(name, names) -> str:
    lower = {n.lower(): n for n in names}
    close = difflib.get_close_matches(name, names, n=5, cutoff=0.6)
    close += [lower[m] for m in difflib.get_close_matches(name.lower(), list(lower), n=5, cutoff=0.6)]
    close = list(dict.fromkeys(close))
    return f"; close matches: {close}" if close else ""


def _effective_types(raw) -> dict:
    """MNE types, with EEG-typed channels named EKG/ECG/EOG/EMG taken as those (EDF types all channels EEG)."""
    out = {}
    for n, t in zip(raw.ch_names, raw.get_channel_types()):
        if t == "eeg":
            t = next((kind for rx, kind in _NAME_TYPES if rx.match(n)), t)
        out[n] = t
    return out


def _select_channels(path, raw, bads, channels, channel_types, n_channels, types=None) -> list[str]:
    types = dict(zip(raw.ch_names, raw.get_channel_types())) if types is None else types
    if channels is not None:
        if n_channels is not None:
            raise _err(path, "give channels= or n_channels=, not both")
        chans = [channels] if isinstance(channels, str) else [str(c) for c in channels]
        if not chans:
            raise _err(path, "channels= is empty")
        for c in chans:
            if c not in types:
                raise _err(path, f"no channel named {c!r}{_close_matches(c, raw.ch_names)} "
                           f"(the file has {len(types)} channels: {raw.ch_names[:12]}…)")
            if c in bads:
                raise _err(path, f"channel {c!r} is bad ({bads[c]}); remove it from channels=")
        dup = sorted({c for c in chans if chans.count(c) > 1})
        if dup:
            raise _err(path, f"channels= names {dup} more than once")
        return chans
    wanted = None if channel_types is None else {channel_types} if isinstance(channel_types, str) \
        else set(channel_types)
    pool = [c for c in raw.ch_names if c not in bads and
            (types[c] in wanted if wanted is not None else types[c] not in ("stim", "syst"))]
    if not pool:
        present = sorted(set(types.values()))
        raise _err(path, f"no channels left: channel_types={sorted(wanted) if wanted else None} matched none of "
                   f"the {len(types) - len(bads)} good channels (types present: {present}; "
                   f"{len(bads)} bad channels excluded)")
    if n_channels is not None:
        if isinstance(n_channels, bool) or int(n_channels) != n_channels or n_channels < 1:
            raise _err(path, f"n_channels must be a positive integer, got {n_channels!r}")
        if n_channels > len(pool):
            raise _err(path, f"n_channels={n_channels} but only {len(pool)} good channels of the selected types")
        pool = pool[: int(n_channels)]
    return pool


def _check_mark(path, value, name, duration, notes=()):
    """A seizure mark given by the user, inside the recording; one outside a truncated file blames the
    truncation (``notes``: the reader's warnings)."""
    if value is None:
        return None
    v = float(value)
    if not np.isfinite(v) or not 0 <= v <= duration:
        cut = next((n for n in notes if n.startswith("truncated")), None)
        if cut is not None and np.isfinite(v) and v > duration:
            raise _err(path, f"the file is truncated ({cut.split(': ', 1)[-1]}), so {name}={value!r} s lies "
                       f"beyond its end ({duration:g} s)")
        raise _err(path, f"{name}={value!r} s is outside the recording (0 … {duration:g} s)")
    return v


def read_recording(
    path,
    *,
    channels: Sequence[str] | None = None,
    channel_types: Sequence[str] | None = ("ecog", "seeg"),
    n_channels: int | None = None,
    onset: float | None = None,
    offset: float | None = None,
    sfreq: float | None = None,
    scale: float | None = None,
    detect_bads: bool = False,
    keep_identifiers: bool = False,
    preload: bool = False,
    soz: Sequence[str] | None = None,
    allow_external: bool = False,
    onset_description=None,
    offset_description=None,
) -> Recording:
    """Open an intracranial recording (see the module docstring for the formats).

    Parameters
    ----------
    path : str or Path
        A file, or a BIDS root folder holding one iEEG recording.
    channels : sequence of str, optional
        Use exactly these channels, in this order (types are then not checked).
    channel_types : sequence of str or None
        Otherwise use the good channels of these MNE types (None: any data type).
    n_channels : int, optional
        Keep only the first ``n_channels`` of those.
    onset, offset : float, optional
        Seizure onset/offset in seconds from the first sample; override the
        file's marks (``onset_source="user"``).
    sfreq : float, optional
        Sampling rate: required where the file has none (NeuroVista ``.mat``),
        otherwise checked against the file's.
    scale : float, optional
        Factor from the stored values to volts for ``.mat`` (default 1e-6,
        µV assumed) and ``.rda`` (default 1e-9, nV assumed) files.
    detect_bads : bool
        Also scan the selected channels (chunk by chunk) and exclude the ones
        the default :class:`~ecogsteer.preprocessing.preprocess.Preprocessing` drops
        (non-finite, flat, implausible; extreme and seizure-onset-zone
        channels are kept, see :meth:`~ecogsteer.preprocessing.preprocess.Preprocessing.triage`).
    keep_identifiers : bool
        Keep the header's subject/measurement identifiers in ``raw.info``.
    preload : bool
        Load the data into memory (the default reads slices on demand).
    soz : sequence of str, optional
        Seizure-onset-zone channels; replace the file's labels
        (``soz_source="user"``).  Every name must be a channel of the file.
    allow_external : bool
        Follow references out of the recording's folder: a BrainVision
        ``DataFile``/``MarkerFile`` elsewhere, HDF5 external links, external
        storage or virtual datasets in a v7.3 ``.mat``.  Refused by default.
    onset_description, offset_description : str or sequence of str, optional
        The annotation description(s) that mean seizure onset / offset (matched
        without regard to case), as in :meth:`Recording.from_raw`; by default
        a description containing "onset" / "offset" (or "seizure"/"sz").

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        Missing or unsupported file, missing variables, wrong shapes, a
        sampling rate that does not match, unknown channel names, or no
        channel left; the message names the file.

    Examples
    --------
    >>> import os, tempfile, mne
    >>> info = mne.create_info(["G1", "G2", "EKG"], 250.0, ["ecog", "ecog", "ecg"])
    >>> path = os.path.join(tempfile.mkdtemp(), "sub-01_raw.fif")
    >>> _ = mne.io.RawArray(np.zeros((3, 2500)), info, verbose="error").save(path, verbose="error")
    >>> rec = read_recording(path)
    >>> rec.channels, rec.sfreq, rec.duration
    (('G1', 'G2'), 250.0, 10.0)
    """
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"recording not found: {path}")
    check_input_file(path, "recording", RecordingError, allow_dir=True)  # a FIFO or device: refused, not opened
    raw, fmt, bads, f_on, f_off, source, sidecars, path, (soz_file, soz_source), notes = _load(
        path, sfreq=sfreq, scale=scale, preload=preload, allow_external=allow_external,
        onset_description=onset_description, offset_description=offset_description)
    if not keep_identifiers:
        _anonymize(raw)
    duration = raw.n_times / raw.info["sfreq"]
    inside = [t if t is not None and 0 <= t <= duration else None for t in (f_on, f_off)]
    if inside != [f_on, f_off]:
        logger.warning("%s: seizure marks outside the recording are ignored", path.name)
        f_on, f_off = inside
        source = source if f_on is not None or f_off is not None else None
    if onset is not None or offset is not None:  # the user's marks replace the file's
        f_on = _check_mark(path, onset, "onset", duration, notes)
        f_off = _check_mark(path, offset, "offset", duration, notes)
        source = "user"
    if f_on is not None and f_off is not None and f_off <= f_on:
        raise _err(path, f"seizure offset {f_off:g} s is not after the onset {f_on:g} s")
    if soz is not None:  # the user's labels replace the file's
        names = [soz] if isinstance(soz, str) else [str(c) for c in soz]
        for c in names:
            if c not in raw.ch_names:
                raise _err(path, f"seizure-onset-zone channel {c!r} is not in the file{_close_matches(c, raw.ch_names)}")
        soz_file, soz_source = tuple(dict.fromkeys(names)), "user"
    chans = _select_channels(path, raw, bads, channels, channel_types, n_channels)
    for c in soz_file:
        if c in bads:
            logger.warning("%s: seizure-onset-zone channel %s is excluded: %s", path.name, c, bads[c])
    rec = Recording(raw, str(path), fmt, raw.info["sfreq"], tuple(chans), bads, f_on, f_off, source,
                    sidecars=sidecars, soz_channels=soz_file, soz_source=soz_source, warnings=notes)
    if detect_bads:
        from ..preprocessing.preprocess import Preprocessing

        dropped, _ = Preprocessing().triage(rec.find_bad_channels(), soz_file)
        if dropped:
            if channels is not None:
                raise _err(path, f"requested channels are bad: {listing(f'{k} ({v})' for k, v in dropped.items())}")
            rec = rec.exclude(dropped)
    return rec
