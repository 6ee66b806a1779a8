"""BIDS-derivatives layout of ecogsteer outputs (``--layout bids``).

The results of a recording are written next to the data they came from, in
the layout of the BIDS derivatives specification (BIDS 1.9, "Derivatives")::

    <root>/derivatives/ecogsteer/
        dataset_description.json                   DatasetType "derivative", GeneratedBy ecogsteer
        sub-<label>/[ses-<label>/]ieeg/
            sub-<label>[_ses-<label>][_task-…][_acq-…][_run-…]_desc-dtlfon_estimates.npz
            …_desc-dtlfon_estimates.json           estimation.json (settings, flags, channels)
            …_desc-dtlfon_windows.tsv              windows.csv as TSV, one row per window
            …_desc-dtlfon_channels.tsv             channels.csv as TSV, one row per channel
            …_desc-dtlfon_steering<Problem>.npz    steering.npz of each problem built on this recording
            …_desc-dtlfon_steering<Problem>.json   its summary.json

``desc-dtlfon`` names the model (discrete-time linear fractional-order
network).  The entities come from the recording's file name when it is a
BIDS name (``sub-01_ses-ictal_task-rest_run-1_ieeg.edf``), else ``sub`` is the
recording's name with every non-alphanumeric character removed; ``subject``
and ``session`` override them.  Every file is written atomically.

The contents are the contract files of ``docs/contracts.md`` unchanged (the
TSVs are the CSVs with tabs), so every reader of those files reads these too.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

from .. import __version__
from ..atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from ..errors import EcogsteerError

__all__ = ["ENTITIES", "bids_entities", "derivatives_root", "derivative_path", "write_estimate_derivatives",
           "write_steering_derivatives", "write_dataset_description"]

#: The entities kept from a BIDS file name, in the order BIDS prescribes.
ENTITIES = ("sub", "ses", "task", "acq", "run")
DESC = "dtlfon"
PIPELINE = "ecogsteer"


def _label(text, what: str) -> str:
    label = re.sub(r"[^A-Za-z0-9]", "", str(text))
    if not label:
        raise EcogsteerError(f"BIDS layout: {what} {text!r} has no letter or digit to make a BIDS label of")
    return label


def bids_entities(path_or_name, *, subject: str | None = None, session: str | None = None) -> dict:
    """The BIDS entities (``sub``, ``ses``, ``task``, ``acq``, ``run``) of a recording.

    Examples
    --------
    >>> bids_entities("data/sub-pt01_ses-presurgery_task-ictal_acq-ecog_run-01_ieeg.vhdr")
    {'sub': 'pt01', 'ses': 'presurgery', 'task': 'ictal', 'acq': 'ecog', 'run': '01'}
    >>> bids_entities("Seizure_1.mat")
    {'sub': 'Seizure1'}
    >>> bids_entities("Seizure_1.mat", subject="nv01", session="sz1")
    {'sub': 'nv01', 'ses': 'sz1'}
    """
    name = Path(str(path_or_name)).name
    found = dict(re.findall(r"(?:^|_)(sub|ses|task|acq|run)-([A-Za-z0-9]+)", name))
    ent = {k: found[k] for k in ENTITIES if k in found}
    if "sub" not in ent:
        ent = {"sub": _label(name.split(".")[0], "recording name")}
    if subject is not None:
        ent["sub"] = _label(subject, "subject")
    if session is not None:
        ent["ses"] = _label(session, "session")
    return ent


def derivatives_root(root) -> Path:
    """``<root>/derivatives/ecogsteer``."""
    return Path(root) / "derivatives" / PIPELINE


def derivative_path(root, entities: dict, suffix: str, ext: str) -> Path:
    """``…/sub-X/[ses-Y/]ieeg/sub-X[_ses-Y]…_desc-dtlfon_<suffix><ext>`` under :func:`derivatives_root`."""
    folder = derivatives_root(root) / f"sub-{entities['sub']}"
    if "ses" in entities:
        folder = folder / f"ses-{entities['ses']}"
    stem = "_".join(f"{k}-{entities[k]}" for k in ENTITIES if k in entities)
    return folder / "ieeg" / f"{stem}_desc-{DESC}_{suffix}{ext}"


def write_dataset_description(root, *, pipeline: str | None = None, sources=()) -> Path:
    """``dataset_description.json`` of the derivatives folder (written once; kept if present)."""
    path = derivatives_root(root) / "dataset_description.json"
    if path.exists():
        return path
    desc = {"Name": f"ecogsteer derivatives{f' ({pipeline})' if pipeline else ''}", "BIDSVersion": "1.9.0",
            "DatasetType": "derivative",
            "GeneratedBy": [{"Name": "ecogsteer", "Version": __version__,
                             "Description": "Discrete-time linear fractional-order network (DTLFON) models per "
                                            "window and the inputs that steer one model into another"}]}
    if sources:
        desc["SourceDatasets"] = [{"URL": str(s)} for s in sources]
    return atomic_write_json(path, desc)


def _csv_to_tsv(path: Path) -> str:
    out = io.StringIO()
    writer = csv.writer(out, delimiter="\t", lineterminator="\n")
    with open(path, newline="") as f:
        for row in csv.reader(f):
            writer.writerow(["n/a" if v == "" else v for v in row])
    return out.getvalue()


def write_estimate_derivatives(root, entities: dict, files: dict, *, pipeline: str | None = None) -> dict:
    """Place the files of :func:`ecogsteer.pipeline.estimate.write_estimates` (``files``: its return value) in the layout.

    Returns ``{"estimates", "json", "windows", "channels", "description"}`` → paths.
    """
    write = {
        "estimates": (files["estimates"], derivative_path(root, entities, "estimates", ".npz"), None),
        "json": (files["json"], derivative_path(root, entities, "estimates", ".json"), None),
        "windows": (files["windows"], derivative_path(root, entities, "windows", ".tsv"), _csv_to_tsv),
        "channels": (files["channels"], derivative_path(root, entities, "channels", ".tsv"), _csv_to_tsv),
    }
    out = {"description": write_dataset_description(root, pipeline=pipeline)}
    for key, (src, dst, convert) in write.items():
        src = Path(src)
        out[key] = atomic_write_text(dst, convert(src)) if convert else atomic_write_bytes(dst, src.read_bytes())
    return out


def write_steering_derivatives(root, entities: dict, files: dict, problem: str) -> dict:
    """Place ``steering.npz``/``summary.json`` (``files`` of :func:`ecogsteer.io.results.write_steering`) of the
    problem ``problem`` as ``…_desc-dtlfon_steering<Problem>.npz/.json``."""
    suffix = "steering" + "".join(p[:1].upper() + p[1:] for p in re.split(r"[^A-Za-z0-9]+", str(problem)) if p)
    out = {}
    for key, ext in (("steering", ".npz"), ("summary", ".json")):
        src = Path(files[key])
        out[key] = atomic_write_bytes(derivative_path(root, entities, suffix, ext), src.read_bytes())
    return out
