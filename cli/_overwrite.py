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
Just before temporaries are renamed into place (the files of one output set together), the
record learns their contents too (``also``), one write per folder, so that a run killed
between those renames and the final record still leaves outputs the record vouches for: the
next run replaces the old or the new ones without ``--force``. Each output is hashed once:
the final record takes the digest learnt before the rename while the file is still that one.

Before any work, :func:`check_paths` refuses outputs that cannot be written safely: an empty
path, a symbolic link (an output is replaced by a rename, which would replace the link, not
what it points to), two outputs naming one file, and an output that is, holds or lies inside
an input. While a verb writes, the folders of its outputs are locked
(``.gazeshare-lock``, an advisory ``flock`` released when the process ends, even killed; the
protocol is gazeshare._io's): a second writer into one folder is refused with one line
naming the holder.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

RECORD = ".gazeshare-written.json"
VERB = "?"  # the verb running (set by the command line), named in a lock's holder line
FORMAT = "gazeshare.written"
SCHEMA_VERSION = 1


def add_force(parser, what: str = "outputs") -> None:
    folders = "folder" in what
    removes = ("the whole folder is replaced: every file in it is removed, also files "
               "gazeshare did not write" if folders else
               "their contents are lost, also of files gazeshare did not write")
    parser.add_argument("--force", action="store_true",
                        help=f"replace existing {what} even if gazeshare did not write them "
                        f"(or they were changed since): {removes}; without it they are "
                        "refused")


_HASHED: dict = {}
"""real path an output is renamed to -> (its file's identity, its digest): what the record
learnt just before the rename, taken again by the final record, so each output is hashed
once."""


def _identity(st) -> tuple:
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def _hash(fh) -> dict:
    from gazeshare._io import sha256_of

    digest, size = sha256_of(fh)
    return {"size": size, "sha256": digest}


def _digest(path: Path) -> dict:
    """Size and sha256 of the file at ``path``."""
    with open(path, "rb") as fh:
        return _hash(fh)


def _digest_before_rename(tmp: Path, final: Path) -> dict:
    """:func:`_digest` of a temporary about to be renamed to ``final``, remembered there."""
    with open(tmp, "rb") as fh:
        identity = _identity(os.fstat(fh.fileno()))
        digest = _hash(fh)
    _HASHED[_real(final)] = (identity, digest)
    return dict(digest)


def _digest_written(path: Path) -> dict:
    """:func:`_digest` of an output just written: the one taken before its rename while the
    file is still that one (same inode, size and modification time)."""
    known = _HASHED.pop(_real(path), None)
    with open(path, "rb") as fh:
        if known is not None and known[0] == _identity(os.fstat(fh.fileno())):
            return dict(known[1])
        return _hash(fh)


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
    atomic_write_text(folder / RECORD, json.dumps(doc, indent=1) + "\n", alone=True)


def _ours(path: Path, record: dict, name: str) -> bool:
    entry = record.get(name)
    if not isinstance(entry, dict):
        return False
    also = entry.get("also") if isinstance(entry.get("also"), list) else []
    known = [e for e in (entry, *also) if isinstance(e, dict)]
    try:
        size = os.stat(path).st_size
        if not any(e.get("size") == size for e in known):
            return False
        digest = _digest(path)["sha256"]
    except OSError:
        return False
    return any(e.get("size") == size and e.get("sha256") == digest for e in known)


def _is_temp(name: str) -> bool:
    from gazeshare._io import is_temp_name

    return is_temp_name(name)


def check_files(paths, *, force: bool, inputs: dict | None = None) -> None:
    """Refuse (InputError) to replace an existing file gazeshare did not write, unless
    ``force``; a folder where a file is expected is always refused."""
    from gazeshare.errors import InputError

    check_paths({"output": list(paths)}, inputs)
    paths = [Path(p) for p in paths]
    lock_folders(paths, VERB)
    _finish_killed_sets(paths)
    records = {}
    for path in paths:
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
    expect(paths, "file")


def _folder_files(folder: Path) -> list:
    from gazeshare._io import LOCK

    out = []
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if not _is_temp(d)]
        out += [Path(root, name).relative_to(folder).as_posix() for name in files
                if not _is_temp(name) and name not in (LOCK, RECORD)]
    return sorted(out)


def _key(folder: Path) -> str:
    return folder.name + "/"


def check_folder(path, *, force: bool, inputs: dict | None = None) -> None:
    """Refuse (InputError) to replace an output folder holding files gazeshare did not
    write there (or changed since), unless ``force``."""
    from gazeshare.errors import InputError

    check_paths({"-o": path}, inputs)
    folder = Path(path)
    lock_folders([folder], VERB)
    _finish_killed_sets([folder])
    expect([folder], "folder")
    if not os.path.lexists(folder):
        return
    if not folder.is_dir():
        raise InputError(f"{folder}: exists and is not a folder")
    if force:
        return
    where = Path(os.path.abspath(folder))  # "." and "a/.." name their folder too
    entry = _read_record(where.parent).get(_key(where), {})
    record = entry.get("files") if isinstance(entry.get("files"), dict) else {}
    also = entry.get("also") if isinstance(entry.get("also"), dict) else {}
    foreign = [rel for rel in _folder_files(folder)
               if not _ours(folder / rel, record, rel) and not _ours(folder / rel, also, rel)]
    if foreign:
        from gazeshare._io import clip

        shown = ", ".join(clip(f, 60) for f in foreign[:3])
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise InputError(f"{folder}: holds files gazeshare did not write (or that were changed "
                         f"since): {shown}{more}; --force would replace the folder and delete "
                         "them: choose another folder, or give --force")


def _update_record(parent: Path, changes: dict, keep=()) -> None:
    # entries whose file or folder is gone are dropped (but those about to be renamed in)
    record = {k: v for k, v in _read_record(parent).items() if k in keep or
              ((parent / k).is_dir() if k.endswith("/") else (parent / k).is_file())}
    record.update(changes)
    _write_record(parent, record)


def record_files(paths) -> None:
    """Add written files to their folders' records."""
    by_folder = {}
    for path in map(Path, paths):
        if path.is_file():
            by_folder.setdefault(Path(os.path.abspath(path)).parent, []).append(path)
    for parent, files in by_folder.items():
        _update_record(parent, {p.name: _digest_written(p) for p in files})


def record_folder(path) -> None:
    """Record every file of an output folder gazeshare has just written as a whole."""
    folder = Path(os.path.abspath(path))
    files = {rel: _digest_written(folder / rel) for rel in _folder_files(folder)}
    _update_record(folder.parent, {_key(folder): {"files": files}})


# ---------------------------------------------------------------------------------------
# Before any work: paths that cannot be written safely, and the lock of each output folder.


def _real(path) -> str:
    return os.path.realpath(os.path.abspath(path))


def _inside(inner: str, outer: str) -> bool:
    return inner == outer or inner.startswith(outer.rstrip(os.sep) + os.sep)


def check_paths(outputs: dict, inputs: dict = None) -> None:
    """Refuse (InputError), before any work, outputs that cannot be written safely.

    ``outputs``/``inputs`` map what names them (``--trace``, ``-o``, ``input``) to a path
    (or a list of paths); an input that does not exist is left to its reader.
    """
    from gazeshare.errors import InputError
    from gazeshare._io import one_line

    outs = [(flag, p) for flag, v in outputs.items() if v is not None
            for p in (v if isinstance(v, (list, tuple)) else [v])]
    ins = [(flag, p) for flag, v in (inputs or {}).items() if v is not None
           for p in (v if isinstance(v, (list, tuple)) else [v])]
    seen = {}
    for flag, path in outs:
        text = os.fspath(path)
        if not text.strip():
            raise InputError(f"{flag}: an empty path; give a file or folder name")
        if os.path.islink(text):
            raise InputError(f"{one_line(text)}: is a symbolic link; an output is replaced by "
                             "a rename, which would replace the link and not what it points "
                             f"to: give {one_line(os.path.realpath(text))} itself ({flag})")
        real = _real(text)
        if real in seen:
            same = (f"{seen[real][0]} and {flag} name" if seen[real][0] != flag
                    else f"two {flag} paths name")
            raise InputError(f"{one_line(text)}: {same} the same file (one output would "
                             "overwrite the other); give each its own")
        seen[real] = (flag, text)
    for flag, path in ins:
        text = os.fspath(path)
        if not text or not os.path.exists(text):
            continue
        rin = _real(text)
        for real, (oflag, otext) in seen.items():
            if _inside(rin, real):
                raise InputError(f"{one_line(otext)}: {oflag} is (or holds) the input "
                                 f"{one_line(text)}; writing it would replace what is read: "
                                 "choose another output")
            if os.path.isdir(rin) and _inside(real, rin):
                raise InputError(f"{one_line(otext)}: {oflag} lies inside the input folder "
                                 f"{one_line(text)} (a later read of it would take the output "
                                 "for an input): choose another output")


def _finish_killed_sets(paths) -> None:
    """A killed run's committed output set is finished (under the lock) before the
    outputs are judged, so they are the old set or the new one, never a mix."""
    from gazeshare._io import finish_set

    for folder in {Path(_real(p)).parent for p in paths}:
        finish_set(folder)


def lock_folders(paths, verb: str) -> None:
    """Take the write lock of the folder of each output (file or folder) for this process;
    refuse (InputError) when another gazeshare holds one, naming it. Released at exit (the
    protocol: gazeshare._io._lock)."""
    from gazeshare.errors import InputError
    from gazeshare._io import FolderBusy, holder_line, lock_folder, one_line

    for path in paths:
        folder = Path(_real(path)).parent
        folder.mkdir(parents=True, exist_ok=True)
        try:
            lock_folder(folder, holder_line(verb))
        except FolderBusy as busy:
            raise InputError(f"{one_line(folder)}: another gazeshare is writing here "
                             f"({one_line(busy.holder) or 'holder unknown'}); wait for it to "
                             "finish, or write elsewhere") from None


def release_locks() -> None:
    """Drop this process's locks (each lock file is removed while still held; a killed
    process's lock frees itself) and forget the outputs it expected."""
    from gazeshare._io import unlock_all

    _EXPECTED.clear()
    _HASHED.clear()
    unlock_all()


# ---------------------------------------------------------------------------------------
# The record learns each output just before it is renamed into place.

_EXPECTED: dict = {}  # real path of an output -> "file" or "folder"


def expect(paths, kind: str = "file") -> None:
    """Outputs this verb will write (files, or output folders written as a whole)."""
    from gazeshare._io import BEFORE_RENAME

    for p in paths:
        _EXPECTED[_real(p)] = kind
    if _before_rename not in BEFORE_RENAME:
        BEFORE_RENAME.append(_before_rename)


def _before_rename(pairs) -> None:
    # one record update per folder, however many of its outputs are renamed together
    changes = {}
    for target, tmp in pairs:
        kind = _EXPECTED.get(_real(target))
        if kind is not None:
            changes.setdefault(Path(_real(target)).parent, []).append((target, tmp, kind))
    for parent, items in changes.items():
        record = _read_record(parent)
        update = {}
        for target, tmp, kind in items:
            final = Path(_real(target))
            if kind == "file":
                entry = dict(record.get(target.name) or {})
                new = _digest_before_rename(tmp, final)
                entry["also"] = [new]
                entry.setdefault("size", new["size"])
                entry.setdefault("sha256", new["sha256"])
                update[target.name] = entry
            else:
                key = target.name + "/"
                entry = dict(record.get(key) or {})
                entry.setdefault("files", {})
                entry["also"] = {rel: _digest_before_rename(tmp / rel, final / rel)
                                 for rel in _folder_files(tmp)}
                update[key] = entry
        _update_record(parent, update, keep=tuple(update))
