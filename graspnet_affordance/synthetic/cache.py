"""The synthetic data set's cache entries: a manifest of every file, verified on use, and private run copies.

An entry (``<cache>/synthetic/<digest>/``) is written once, whole (a temporary directory renamed into place),
and then made read-only, so that a write through a link to it fails instead of changing every run that reads
it. Its ``manifest.json`` lists every file with its size and sha256. Before an entry is used, every file's size
is compared with the manifest, and the content of ``samples.csv``, ``dataset.yaml`` and of a sample of the
images (or of all files, ``depth="full"``); a mismatch names the file (:class:`CacheMismatch`), and the caller
regenerates the entry. A run takes its own copy (:func:`copy_entry`: a reflink where the file system has them,
else a plain copy), or hard links where the user asks for them (read-only, shared with the cache).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import stat
from pathlib import Path

from graspnet_affordance.io import _umask

__all__ = ["CacheMismatch", "file_manifest", "verify_entry", "seal_entry", "copy_entry", "SMALL_FILES",
           "SAMPLED_IMAGES"]

SMALL_FILES = ("samples.csv", "dataset.yaml")  # always checked by content
SAMPLED_IMAGES = 64  # images whose content is checked on each use (depth="sample"), beside every file's size
MANIFEST = "manifest.json"


class CacheMismatch(Exception):
    """A cache entry's file differs from its manifest (or the entry has no manifest of its files)."""

    def __init__(self, path: Path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"{path}: {reason}")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files(root: Path) -> list[str]:
    """Every regular file under ``root`` but the manifest, as sorted POSIX paths relative to it."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() and p.name != MANIFEST)


def file_manifest(root: Path) -> dict[str, list]:
    """``{relative path: [size, sha256]}`` of every file of the entry at ``root``."""
    root = Path(root)
    return {rel: [(root / rel).stat().st_size, _sha256(root / rel)] for rel in _files(root)}


def verify_entry(root: Path, depth: str = "sample", seed: int = 0) -> dict:
    """Check the entry at ``root`` against its manifest; returns the manifest.

    Every listed file must exist with its size, and no file may be missing from the list; the contents of
    :data:`SMALL_FILES` are compared always, those of the other files all (``depth="full"``) or
    :data:`SAMPLED_IMAGES` of them drawn with ``seed`` (``depth="sample"``).

    Raises:
        CacheMismatch: naming the first file that differs (or the manifest, when it lists no files).
    """
    root = Path(root)
    path = root / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise CacheMismatch(path, f"no readable manifest ({err})") from None
    files = manifest.get("files")
    if not isinstance(files, dict):
        raise CacheMismatch(path, "the manifest lists no files (an entry of an older version)")
    present = set(_files(root))
    for rel in sorted(set(files) - present):
        raise CacheMismatch(root / rel, "missing")
    for rel in sorted(present - set(files)):
        raise CacheMismatch(root / rel, "not in the manifest")
    for rel, (size, _) in files.items():
        if (root / rel).stat().st_size != size:
            raise CacheMismatch(root / rel, f"{(root / rel).stat().st_size} bytes, the manifest says {size}")
    rest = sorted(set(files) - set(SMALL_FILES))
    if depth == "sample":
        rest = sorted(random.Random(seed).sample(rest, min(SAMPLED_IMAGES, len(rest))))
    elif depth != "full":
        raise ValueError(f"depth: sample or full, got {depth!r}")
    for rel in [r for r in SMALL_FILES if r in files] + rest:
        if _sha256(root / rel) != files[rel][1]:
            raise CacheMismatch(root / rel, "content differs from the manifest (sha256)")
    return manifest


def _private_modes(root: Path) -> None:
    """Directories 0777 and files 0666 less the umask (``mkdtemp`` makes 0700; a copy keeps the source's)."""
    mask = _umask()
    for dirpath, _, filenames in os.walk(root):
        os.chmod(dirpath, 0o777 & ~mask)
        for f in filenames:
            os.chmod(os.path.join(dirpath, f), 0o666 & ~mask)


def seal_entry(root: Path, manifest: dict) -> None:
    """Write ``manifest`` (with every file's size and sha256) into the new entry at ``root`` and make its files
    read-only (directories follow the umask)."""
    root = Path(root)
    _private_modes(root)
    manifest = {**manifest, "files": file_manifest(root)}
    (root / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    ro = ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)
    for p in root.rglob("*"):
        if p.is_file():
            os.chmod(p, stat.S_IMODE(p.stat().st_mode) & ro)


def _reflink(src: str, dst: str) -> bool:
    """Clone ``src`` into a new ``dst`` sharing its blocks copy-on-write (FICLONE: btrfs, XFS, ...); False where
    the file system cannot."""
    try:
        import fcntl
    except ImportError:
        return False
    ficlone = 0x40049409  # _IOW(0x94, 9, int), linux/fs.h
    with open(src, "rb") as s, open(dst, "wb") as d:
        try:
            fcntl.ioctl(d.fileno(), ficlone, s.fileno())
            return True
        except OSError:
            return False


def _copy_file(src: str, dst: str) -> None:
    if not _reflink(src, dst):
        shutil.copyfile(src, dst)


def copy_entry(src: Path, dst: Path, hardlink: bool = False) -> None:
    """The entry at ``src`` as a run's own directory ``dst`` (which must not exist): reflinks or copies with the
    umask's permissions, or, with ``hardlink``, hard links to the cache's read-only files (a write into the run's
    copy then fails, and the user's edit of a file must replace it, not change it in place)."""
    src, dst = Path(src), Path(dst)
    if hardlink:
        shutil.copytree(src, dst, copy_function=os.link)
        mask = _umask()
        for dirpath, _, _ in os.walk(dst):
            os.chmod(dirpath, 0o777 & ~mask)
        return
    shutil.copytree(src, dst, copy_function=_copy_file)
    _private_modes(dst)
