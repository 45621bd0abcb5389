"""A run directory's artefacts read back, each checked: a bad one is one line naming it and its stage.

Every stage writes its artefacts into ``<run>/<stage>/`` atomically (:mod:`graspnet_affordance.io`) and
last a ``done.json`` marker that lists them with their sizes and sha256 and names the data set they were
computed from (:func:`stage_record`). Files can still go bad afterwards: cut off by a full disk or a copy,
replaced by another run's file, deleted. Reading through this module turns each of these into an
:class:`ArtefactError` (a :class:`~graspnet_affordance.errors.UserError`, so the command line prints
one line), which names the file and the stage to run again::

    <run>/protograsps/models.pt: cannot be read (cut off, or not a torch file: ...); rerun stage
    'protograsps': delete <run>/protograsps and start the run again

Torch files load with ``weights_only=True`` and are then checked against what their stage writes
(:func:`check_pose_mixtures`, :func:`check_alignments`, :func:`check_bank`), so a readable file of the
wrong kind is caught before it fails deep inside a later stage.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from graspnet_affordance.errors import UserError

__all__ = ["run_chain", "ArtefactError", "inputs_changed", "STAGE_ARTEFACTS", "load_torch", "load_json", "stage_record",
           "check_finished", "check_pose_mixtures", "check_alignments", "check_bank", "load_pose_mixtures",
           "load_alignments", "load_bank"]

# What each stage leaves in its directory at the least (done.json also lists every file with its size).
STAGE_ARTEFACTS = {
    "protograsps": ("proto_grasps.json", "models.pt"),
    "categorize": ("similarity.csv", "categories.csv", "alignments.pt", "grasp_types.csv", "unified_models.pt",
                   "metrics.json"),
    "visual_learning": ("bank.pt", "bank.json"),
    "evaluate": ("metrics.json", "images.csv", "report.md"),
}
MARKER = "done.json"


class ArtefactError(UserError):
    """A missing, unreadable, foreign or outdated artefact; the message names the file and the stage to rerun."""

    def __init__(self, path: str | os.PathLike, stage: str, problem: str, stage_dir: str | os.PathLike | None = None,
                 remedy: str | None = None):
        self.path, self.stage = Path(path), stage
        self.stage_dir = Path(stage_dir) if stage_dir is not None else _stage_dir_of(self.path, stage)
        remedy = remedy or f"rerun stage {stage!r}: delete {self.stage_dir} and start the run again"
        super().__init__(f"{self.path}: {problem}; {remedy}")


def inputs_changed(path: str | os.PathLike, stage: str, problem: str,
                   stage_dir: str | os.PathLike | None = None) -> ArtefactError:
    """The error for an artefact computed from other inputs than the run's (e.g. another data set)."""
    err = ArtefactError(path, stage, problem, stage_dir)
    return ArtefactError(path, stage, problem, err.stage_dir,
                         remedy=f"start a new run directory, or delete {err.stage_dir} to rerun stage {stage!r}")


def _stage_dir_of(path: Path, stage: str) -> Path:
    for parent in path.parents:
        if parent.name == stage:
            return parent
    return path.parent


def _first_line(err: BaseException, limit: int = 120) -> str:
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)  # KeyError quotes its text
    text = (text.strip().splitlines() or [type(err).__name__])[0]
    return text if len(text) <= limit else text[: limit - 3] + "..."


def load_torch(path: str | os.PathLike, stage: str, check: Callable[[Any], Any] | None = None) -> Any:
    """``torch.load(path, weights_only=True)``, then ``check(obj)``; every failure an :class:`ArtefactError`.

    Args:
        path: the artefact.
        stage: the stage that writes it (named in the message as the one to rerun).
        check: raises ``ValueError`` (or ``TypeError``, ``KeyError``) when the loaded object is not what
            the stage writes; its return value, if not None, is returned instead of the object.
    """
    path = Path(path)
    _require_file(path, stage)
    try:
        with warnings.catch_warnings():  # a foreign pickle's protocol warning would be a second line on stderr
            warnings.simplefilter("ignore")
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # unpickling, zip and EOF errors alike: the bytes are not a whole torch file
        raise ArtefactError(path, stage, f"cannot be read (cut off, or not a torch file: {_first_line(err)})") from None
    return _checked(path, stage, obj, check)


def load_json(path: str | os.PathLike, stage: str, check: Callable[[Any], Any] | None = None) -> Any:
    """A JSON artefact, parsed and checked like :func:`load_torch`."""
    path = Path(path)
    _require_file(path, stage)
    try:
        obj = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ArtefactError(path, stage, f"cannot be read (cut off, or not JSON: {_first_line(err)})") from None
    return _checked(path, stage, obj, check)


def _require_file(path: Path, stage: str) -> None:
    if not path.is_file():
        raise ArtefactError(path, stage, "not a file" if path.exists() else "missing")


def _checked(path: Path, stage: str, obj, check):
    if check is None:
        return obj
    try:
        out = check(obj)
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, RuntimeError) as err:
        raise ArtefactError(path, stage, f"not what stage {stage!r} writes ({_first_line(err)})") from None
    return obj if out is None else out


# --- done.json --------------------------------------------------------------------------------------------

def stage_record(stage_dir: str | os.PathLike) -> dict[str, dict]:
    """Size and sha256 of every file directly in a stage directory (done.json and temporary files aside)."""
    stage_dir = Path(stage_dir)
    if not stage_dir.is_dir():
        return {}
    return {p.name: {"bytes": p.stat().st_size, "sha256": _sha256(p)} for p in sorted(stage_dir.iterdir())
            if p.is_file() and p.name != MARKER and not p.name.startswith(".")}


_HASHES: dict[tuple, str] = {}  # (path, size, mtime) -> sha256: a resumed run checks each file once


def _sha256(path: Path) -> str:
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _HASHES:
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        _HASHES[key] = h.hexdigest()
    return _HASHES[key]


def check_finished(stage_dir: str | os.PathLike, stage: str, dataset_digest: str | None = None,
                   expect: Callable[[dict], str | None] | None = None) -> dict | None:
    """The ``done.json`` of a finished stage, checked; None when the stage has not finished there.

    Raises :class:`ArtefactError` when the marker cannot be read, when an artefact it lists (or one of
    :data:`STAGE_ARTEFACTS`) is missing or differs (size, sha256) from when the stage finished, when the
    stage ran on another data set than ``dataset_digest`` (markers that predate the digest are taken
    as they are), or when ``expect(marker)`` returns a reason why the stage's inputs differ.
    """
    stage_dir = Path(stage_dir)
    marker = stage_dir / MARKER
    if not marker.exists():
        return None
    done = load_json(marker, stage, _check_marker)
    recorded = done.get("artefacts") or {}
    for name in sorted(set(STAGE_ARTEFACTS.get(stage, ())) | set(recorded)):
        path = stage_dir / name
        if not path.is_file():
            raise ArtefactError(path, stage, f"{'not a file' if path.exists() else 'missing'}, though {MARKER} marks "
                                "the stage finished", stage_dir)
        if name not in recorded:
            continue
        size, want = path.stat().st_size, recorded[name]
        if size != want["bytes"]:
            raise ArtefactError(path, stage, f"{size} bytes, but {want['bytes']} when the stage finished (cut off "
                                "or replaced)", stage_dir)
        if _sha256(path) != want["sha256"]:
            raise ArtefactError(path, stage, "changed since the stage finished (its sha256 differs: replaced or "
                                "damaged)", stage_dir)
    found = done.get("dataset_digest")
    if dataset_digest is not None and found is not None and found != dataset_digest:
        raise inputs_changed(marker, stage, f"the stage ran on another data set (digest {found[:12]}, this run's "
                             f"is {dataset_digest[:12]})", stage_dir)
    reason = expect(done) if expect is not None else None
    if reason:
        raise inputs_changed(marker, stage, reason, stage_dir)
    return done


def _check_marker(done) -> None:
    if not isinstance(done, dict):
        raise TypeError(f"expected a JSON object, got {type(done).__name__}")
    recorded = done.get("artefacts", {})
    if not isinstance(recorded, dict) or not all(
            isinstance(v, dict) and isinstance(v.get("bytes"), int) and isinstance(v.get("sha256"), str)
            for v in recorded.values()):
        raise TypeError("'artefacts' must map file names to their bytes and sha256")
    if not isinstance(done.get("dataset_digest", ""), str):
        raise TypeError("'dataset_digest' must be a string")


# --- what each torch artefact holds ------------------------------------------------------------------------

def _tensor(obj, name: str, shape: tuple, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``obj[name]``, a tensor of ``shape`` (None: any size there)."""
    if not isinstance(obj, dict) or name not in obj:
        raise KeyError(f"no {name!r}")
    x = obj[name]
    if not torch.is_tensor(x):
        raise TypeError(f"{name!r} is a {type(x).__name__}, not a tensor")
    if x.dim() != len(shape) or any(s is not None and s != t for s, t in zip(shape, x.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name!r} has shape {tuple(x.shape)}, expected {want}")
    if dtype is not None and x.dtype != dtype:
        raise ValueError(f"{name!r} is {x.dtype}, expected {dtype}")
    return x


def check_pose_mixtures(obj) -> dict:
    """``models.pt`` of protograsps (``unified_models.pt`` of categorize): a ``PoseMixture`` state per key.

    Returns the mixtures rebuilt (``{key: PoseMixture}``).
    """
    from graspnet_affordance.mixtures import PoseMixture

    if not isinstance(obj, dict) or not obj:
        raise TypeError(f"expected a non-empty dict of PoseMixture states, got {type(obj).__name__}")
    out = {}
    for key, state in obj.items():
        if not isinstance(key, str) or not isinstance(state, dict):
            raise TypeError(f"entry {key!r} is not a PoseMixture state")
        K = _tensor(state, "log_weights", (None,)).shape[0]
        for name, shape in (("mean", (K, 3)), ("scale_tril", (K, 3, 3)), ("offset", (K, 3)), ("girdle", (K,)),
                            ("axes", (K, 4, 2)), ("kappa", (K,))):
            try:
                _tensor(state, name, shape)
            except (KeyError, TypeError, ValueError) as err:
                raise ValueError(f"{key}: {err}") from None
        try:
            out[key] = PoseMixture.from_state_dict(state)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{key}: {_first_line(err)}") from None
    return out


def check_alignments(obj) -> dict:
    """``alignments.pt`` of categorize: object ids and, per ordered pair, the alignment and L."""
    if not isinstance(obj, dict) or not isinstance(obj.get("objects"), list):
        raise KeyError("no 'objects' list")
    objects = obj["objects"]
    if not all(isinstance(o, str) for o in objects):
        raise TypeError("'objects' must be strings")
    n = len(objects)
    for name, shape in (("T", (n, n, 4, 4)), ("R", (n, n, 4, 4)), ("S", (n, n, 4, 4)), ("L", (n, n)),
                        ("rotation", (n, n, 4)), ("translation", (n, n, 3)), ("scale_axes", (n, n, 4)),
                        ("scales", (n, n, 3))):
        _tensor(obj, name, shape)
    return obj


def check_bank(obj):
    """``bank.pt`` of visual_learning: a :class:`~graspnet_affordance.detection.ShapeModelBank`'s state, every
    tensor of the shape and kind the bank's other fields imply; returns the bank."""
    from graspnet_affordance.detection.bank import ShapeModelBank

    return ShapeModelBank.from_state_dict(obj, "bank.pt")


def load_pose_mixtures(path: str | os.PathLike, stage: str = "protograsps") -> dict:
    """``{object_id: PoseMixture}`` from ``models.pt`` (or ``{category: PoseMixture}`` from ``unified_models.pt``,
    ``stage="categorize"``)."""
    return load_torch(path, stage, check_pose_mixtures)


def load_alignments(path: str | os.PathLike) -> dict:
    """``alignments.pt`` of categorize, checked (object ids, T, R, S, L and the alignment parameters)."""
    return load_torch(path, "categorize", check_alignments)


def load_bank(stage_dir: str | os.PathLike):
    """``(bank, summary)``: the :class:`~graspnet_affordance.detection.ShapeModelBank` of ``bank.pt`` and the
    ``bank.json`` summary of a visual_learning stage directory, both checked."""
    stage_dir = Path(stage_dir)
    bank = load_torch(stage_dir / "bank.pt", "visual_learning", check_bank)
    summary = load_json(stage_dir / "bank.json", "visual_learning", _check_bank_summary)
    return bank, summary


def _check_bank_summary(summary) -> None:
    if not isinstance(summary, dict) or not isinstance(summary.get("models_learned", 0), int):
        raise TypeError("expected a JSON object with the model counts")


def run_chain(run_dir: str | Path) -> list[Path]:
    """A run directory and the runs it took finished stages from (``from_run=``, as its data-set record says)."""
    runs = [Path(run_dir)]
    while len(runs) < 32:
        record = runs[-1] / "dataset" / "source.json"
        try:
            nxt = json.loads(record.read_text()).get("from_run") if record.is_file() else None
        except (OSError, ValueError):
            nxt = None
        if not nxt or Path(nxt) in runs:
            break
        runs.append(Path(nxt))
    return runs
