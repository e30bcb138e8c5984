"""The one overwrite rule of every verb that writes (docs/conventions.md, "Replacing
earlier output").

gazeshare keeps a record of what it wrote: ``.gazeshare-written.json`` in the folder that
holds its outputs (beside ``trace.csv``, beside an output folder ``calibration/``), with the
size and sha256 of each file it wrote (of each file inside an output folder). Before
writing, a verb checks its outputs:

- a path that does not exist (or an empty folder) is written;
- a file, or every file of a folder, that the record lists with the same size and sha256
  (gazeshare wrote it and nobody changed it since) is replaced;
- anything else is refused with one line naming it, unless ``--force``.

The writers themselves replace atomically (a temporary beside the target, then a rename),
so the rule only decides *whether* to replace. :func:`check_files` / :func:`check_folder`
run before any work; :func:`record_files` / :func:`record_folder` after a successful write.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

RECORD = ".gazeshare-written.json"
FORMAT = "gazeshare.written"
SCHEMA_VERSION = 1
_CHUNK = 1 << 20


def add_force(parser, what: str = "outputs") -> None:
    parser.add_argument("--force", action="store_true",
                        help=f"replace existing {what} that gazeshare did not write (or that "
                        "were changed since); without it they are refused")


def _digest(path: Path) -> dict:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return {"size": size, "sha256": h.hexdigest()}


def _read_record(folder: Path) -> dict:
    """``{relative name: {"size", "sha256"}}`` of a folder's record; empty when there is none
    or it is not ours (a record we cannot read vouches for nothing)."""
    try:
        with open(folder / RECORD, encoding="utf-8") as fh:
            doc = json.load(fh)
        files = doc["files"] if doc.get("format") == FORMAT else {}
        return {str(k): v for k, v in files.items() if isinstance(v, dict)}
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return {}


def _write_record(folder: Path, files: dict) -> None:
    from gazeshare._io import atomic_write_text

    doc = {"format": FORMAT, "schema_version": SCHEMA_VERSION,
           "note": "files gazeshare wrote here, to replace them without --force",
           "files": dict(sorted(files.items()))}
    atomic_write_text(folder / RECORD, json.dumps(doc, indent=1) + "\n")


def _ours(path: Path, record: dict, name: str) -> bool:
    entry = record.get(name)
    if entry is None:
        return False
    try:
        if os.stat(path).st_size != entry.get("size"):
            return False
        return _digest(path)["sha256"] == entry.get("sha256")
    except OSError:
        return False


def _is_temp(name: str) -> bool:
    from gazeshare._io import is_temp_name

    return is_temp_name(name)


def check_files(paths, *, force: bool) -> None:
    """Refuse (InputError) to replace an existing file gazeshare did not write, unless
    ``force``; a folder where a file is expected is always refused."""
    from gazeshare.errors import InputError

    records = {}
    for path in map(Path, paths):
        if not os.path.lexists(path):
            continue
        if path.is_dir():
            raise InputError(f"{path}: is a folder; give a file name")
        if force:
            continue
        folder = Path(os.path.abspath(path)).parent
        if folder not in records:
            records[folder] = _read_record(folder)
        if not _ours(path, records[folder], path.name):
            raise InputError(f"{path}: exists and was not written by gazeshare (or was "
                             "changed since); give --force to replace it")


def _folder_files(folder: Path) -> list:
    out = []
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if not _is_temp(d)]
        out += [Path(root, name).relative_to(folder).as_posix() for name in files
                if not _is_temp(name)]
    return sorted(out)


def _key(folder: Path) -> str:
    return folder.name + "/"


def check_folder(path, *, force: bool) -> None:
    """Refuse (InputError) to replace an output folder holding files gazeshare did not
    write there (or changed since), unless ``force``."""
    from gazeshare.errors import InputError

    folder = Path(path)
    if not os.path.lexists(folder):
        return
    if not folder.is_dir():
        raise InputError(f"{folder}: exists and is not a folder")
    if force:
        return
    where = Path(os.path.abspath(folder))  # "." and "a/.." name their folder too
    entry = _read_record(where.parent).get(_key(where), {})
    record = entry.get("files") if isinstance(entry.get("files"), dict) else {}
    foreign = [rel for rel in _folder_files(folder) if not _ours(folder / rel, record, rel)]
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise InputError(f"{folder}: holds files gazeshare did not write (or that were changed "
                         f"since): {foreign[0]}{more}; give --force to replace the folder, or "
                         "choose another")


def _update_record(parent: Path, changes: dict) -> None:
    # entries whose file or folder is gone are dropped
    record = {k: v for k, v in _read_record(parent).items()
              if ((parent / k).is_dir() if k.endswith("/") else (parent / k).is_file())}
    record.update(changes)
    _write_record(parent, record)


def record_files(paths) -> None:
    """Add written files to their folders' records."""
    by_folder = {}
    for path in map(Path, paths):
        if path.is_file():
            by_folder.setdefault(Path(os.path.abspath(path)).parent, []).append(path)
    for parent, files in by_folder.items():
        _update_record(parent, {p.name: _digest(p) for p in files})


def record_folder(path) -> None:
    """Record every file of an output folder gazeshare has just written as a whole."""
    folder = Path(os.path.abspath(path))
    files = {rel: _digest(folder / rel) for rel in _folder_files(folder)}
    _update_record(folder.parent, {_key(folder): {"files": files}})
