"""Atomic file output: write a temp file beside the target, fsync, rename.

A reader never sees a half-written file, and a failure leaves the old file (or
nothing) in place. Every temporary file or folder is named
``.<target name>.<random><TEMP_MARK>[<suffix>]`` (:func:`temp_name`), which no reader
accepts as input (:func:`gazeshare._io.open_input` refuses the mark). Before a
process first writes into a folder, :func:`sweep_stale` removes what killed runs left
there: temporaries older than this run and owned by this user (also the names older
versions used). An output folder is replaced by :func:`swap_in_dir`, crash-safe at every
instant: the old or the new output is at ``DIR``, never neither. Several files that belong
together are swapped in as one set (:func:`output_set`): a journal lists the renames, and
a set a killed run left half renamed is completed (:func:`finish_set`) before anyone reads
or replaces a file of it.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

from ._names import JOURNAL, TEMP_MARK

# mkstemp creates files 0600; give outputs the permissions open() would (read once, at import).
UMASK = os.umask(0)
os.umask(UMASK)

RUN_STARTED = time.time()
"""When this run started (this module's import): older temporaries are from earlier runs."""

OLD_MARK = TEMP_MARK + "-old"

_DEFERRED: list = []  # the renames of the open output_set, innermost last
"""The previous output folder while :func:`swap_in_dir` falls back to two renames."""

# names older gazeshare versions gave their temporaries (removed the same way)
_LEGACY = re.compile(r"^\..+\.(partial-[a-z0-9_]{8}|old-[a-z0-9_]{8}|partial|"
                     r"[a-z0-9_]{8}\.(tmp|part))$")

_SWEPT: set = set()

BEFORE_RENAME: list = []
"""Callables ``(pairs)``, ``pairs`` a list of ``(target, tmp)``, run once when complete
temporaries are about to replace their targets (files or folders; all the files of an
:func:`output_set` in one call): the command line's ownership record learns the new contents
first, so that a kill between the renames and the record's update still leaves outputs it
vouches for."""


def _step(name: str, where=None) -> None:
    """A point between two steps of an output write in folder ``where`` (the
    fault-injection tests stop here)."""


def _before_rename(pairs) -> None:
    pairs = [(Path(target), Path(tmp)) for target, tmp in pairs]
    for hook in list(BEFORE_RENAME):
        hook(pairs)


def is_temp_name(name: str) -> bool:
    """Whether a file or folder name is one of gazeshare's temporaries (never an input)."""
    return TEMP_MARK in name or bool(_LEGACY.match(name))


def sweep_stale(folder, *, now: float | None = None) -> list:
    """Remove the temporaries killed runs left in ``folder``; return what was removed.

    Only gazeshare's temporary names (:func:`is_temp_name`), only entries owned by this
    user and last modified before this run started (``now``). An output folder that a
    killed :func:`swap_in_dir` left aside (``OLD_MARK``) is put back when its ``DIR`` is
    missing, instead of being removed. A set of outputs a killed run left half renamed
    is completed first (:func:`finish_set`). Each folder is swept once per run.
    """
    folder = Path(folder)
    key = os.path.abspath(folder)
    if now is None and key in _SWEPT:
        return []
    _SWEPT.add(key)
    cutoff = RUN_STARTED if now is None else now
    uid = os.getuid() if hasattr(os, "getuid") else None
    removed = finish_set(folder)
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in sorted(entries, key=lambda e: e.name):
        name = entry.name
        if not is_temp_name(name):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if (uid is not None and st.st_uid != uid) or st.st_mtime >= cutoff:
            continue
        path = Path(entry.path)
        if name.endswith(OLD_MARK) and entry.is_dir(follow_symlinks=False):
            target = folder / _target_of(name)
            if not os.path.lexists(target):
                with contextlib.suppress(OSError):
                    os.rename(path, target)  # the killed swap's old output, back in place
                    removed.append(path)
                    continue
        with contextlib.suppress(OSError):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(path)
            else:
                os.unlink(path)
            removed.append(path)
    return removed


def _journal(folder: Path):
    """The ``[[temporary, target], ...]`` renames of ``folder``'s journal; None when there is
    none, or it is not one we wrote."""
    import json

    try:
        with open(folder / JOURNAL, encoding="utf-8") as fh:
            pairs = json.load(fh)["renames"]
        pairs = [(str(t), str(p)) for t, p in pairs]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not all("/" not in t + p and TEMP_MARK in t for t, p in pairs):
        return None
    return pairs


def _rename_rest(folder: Path, pairs) -> tuple:
    """The renames of a journal a killed run left undone (a temporary already gone was
    renamed before the kill), then the journal goes: ``(temporaries renamed, the OSError
    that stopped it or None)``; a journal whose renames fail stays (the set is still marked
    unfinished). Only under the folder's lock: :func:`finish_set`."""
    done = []
    for tmp_name, target_name in pairs:
        tmp = folder / tmp_name
        if not os.path.lexists(tmp):
            continue  # renamed before the kill
        try:
            os.replace(tmp, folder / target_name)
        except OSError as exc:
            return done, exc
        done.append(tmp)
    fsync_dir(folder)
    try:
        os.unlink(folder / JOURNAL)
    except FileNotFoundError:
        pass
    except OSError as exc:
        return done, exc
    return done, None


SETTLE_WAIT_S = 5.0
"""How long a reader waits for another process's commit of an output set to finish."""


def finish_set(folder, reading: str | None = None) -> list:
    """Make ``folder``'s outputs whole before they are read or replaced: when a journal says
    a set of them was being swapped in (:func:`output_set`), complete the swap
    (the rest of its renames, under the folder's lock) or refuse (InputError, one line).

    ``reading``: the name of the file a reader opens; a set it is not part of is left alone.
    A writer (which holds the lock) finishes the set at once. A reader takes the lock for
    the moment of the renames; when a live writer holds it (its commit in progress), the
    reader waits up to :data:`SETTLE_WAIT_S` for the set to be in place. Returns the
    temporaries renamed into place.
    """
    from gazeshare.errors import InputError

    from ._lock import BRIEF, FolderBusy, folder_locked, holder_line
    from ._names import one_line, os_error_line

    folder = Path(folder)
    if not os.path.lexists(folder / JOURNAL):
        return []
    pairs = _journal(folder)
    if pairs is None or (reading is not None and reading not in {p for _, p in pairs}):
        return []
    names = ", ".join(one_line(p) for _, p in pairs)
    deadline = time.monotonic() + SETTLE_WAIT_S
    while True:
        try:
            with folder_locked(folder, BRIEF + holder_line("(finishing an interrupted "
                                                           "replacement)")):
                done, failed = _rename_rest(folder, pairs)
        except FolderBusy as busy:
            if not os.path.lexists(folder / JOURNAL):
                return []  # the holder finished it
            if time.monotonic() > deadline:
                raise InputError(f"{one_line(folder)}: another gazeshare "
                                 f"({one_line(busy.holder) or 'holder unknown'}) is replacing "
                                 f"{names} here and has not finished; read them again once "
                                 "it has") from None
            time.sleep(0.05)
            continue
        except OSError as exc:  # the lock file cannot be made: a read-only folder
            failed = exc
        if failed is not None:
            raise InputError(_unfinished(folder, names, os_error_line(failed))) from None
        return done


def _unfinished(folder: Path, names: str, reason: str) -> str:
    from ._names import one_line

    return (f"{one_line(folder)}: a gazeshare command was stopped while it replaced {names} "
            f"as one set, and the set cannot be completed here ({reason}); run that command "
            "again to write the set whole")


def _target_of(temp: str) -> str:
    # ".<name>.<8 random><mark>..." -> "<name>"
    stem = temp[1:].split(TEMP_MARK, 1)[0]
    return stem.rsplit(".", 1)[0]


def temp_name(path, suffix: str = "") -> tuple:
    """``(prefix, suffix)`` for ``mkstemp``/``mkdtemp`` beside ``path`` (see module doc)."""
    return f".{Path(path).name}.", TEMP_MARK + suffix


def _prepare(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path.parent)


def new_temp_file(path, suffix: str = "") -> tuple:
    """``(fd, tmp path)`` of a new temporary file beside ``path`` (mode as ``open`` gives)."""
    path = Path(path)
    _prepare(path)
    prefix, suf = temp_name(path, suffix)
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suf, dir=path.parent)
    os.fchmod(fd, 0o666 & ~UMASK)
    return fd, Path(tmp)


def new_temp_dir(path) -> Path:
    """A new, empty temporary folder beside ``path`` (mode as ``mkdir`` gives)."""
    path = Path(path)
    _prepare(path)
    prefix, suf = temp_name(path)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, suffix=suf, dir=path.parent))
    os.chmod(tmp, 0o777 & ~UMASK)
    _SWEPT.add(os.path.abspath(tmp))  # nothing stale inside a folder made now
    return tmp


@contextlib.contextmanager
def atomic_path(path, *, suffix=None, alone: bool = False, durable: bool = True):
    """Yield a temporary path in the target's folder; on success it replaces ``path``.

    For libraries that want a filename (``DataFrame.to_parquet``, ``savefig``).
    The temp name ends with the target's suffix so format detection still works.
    Inside an :func:`output_set` the rename waits for the set, unless ``alone``.
    ``durable=False``: no fsync of the file or its folder (still atomic), for files
    inside a temporary folder that :func:`swap_in_dir` syncs as a whole.
    """
    path = Path(path)
    fd, tmp = new_temp_file(path, suffix if suffix is not None else path.suffix)
    os.close(fd)
    try:
        yield tmp
        if durable:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        _step("file written", path.parent)
        replace_into(tmp, path, alone=alone, durable=durable)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def replace_into(tmp, path, *, alone: bool = False, durable: bool = True) -> None:
    """Rename the complete, synced temporary ``tmp`` onto ``path`` (or, inside an
    :func:`output_set` and not ``alone``, at the end of the set, with the others);
    ``durable=False``: the folder is not synced after the rename."""
    tmp, path = Path(tmp), Path(path)
    if _DEFERRED and not alone:
        _DEFERRED[-1].append((tmp, path))
        return
    _before_rename([(path, tmp)])
    _step("record updated", path.parent)
    os.replace(tmp, path)
    _step("file in place", path.parent)
    if durable:
        fsync_dir(path.parent)


@contextlib.contextmanager
def output_set():
    """Files written inside are renamed into place together, as one set, at the end.

    A kill at any instant leaves the old set or the new one: the renames are listed in
    the folder's journal (:data:`JOURNAL`) first, and whoever next opens a file of the set
    finishes them (:func:`finish_set`): a reader through
    :func:`gazeshare._io.open_input`, a writer before it writes there; before the journal,
    the new files are only temporaries, swept as usual. On failure inside, no rename
    happens and the temporaries go.
    """
    pairs = []
    _DEFERRED.append(pairs)
    try:
        yield pairs
    except BaseException:
        _DEFERRED.remove(pairs)
        for tmp, _ in pairs:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        raise
    _DEFERRED.remove(pairs)
    commit_set(pairs)


def commit_set(pairs) -> None:
    """Rename ``(tmp, target)`` pairs as one set (see :func:`output_set`). A Ctrl-C that
    comes meanwhile is raised once the set is in place (:func:`hold_interrupt`)."""
    try:
        _commit(pairs)
    except BaseException:
        _HELD_INTERRUPT.clear()
        raise
    if _HELD_INTERRUPT:
        _HELD_INTERRUPT.clear()
        raise KeyboardInterrupt


_HELD_INTERRUPT: list = []


def hold_interrupt(frame) -> bool:
    """For a Ctrl-C handler: when ``frame`` runs inside the renames of an output set
    (:func:`commit_set`), the interrupt is held and raised as soon as they are done, so
    that it never leaves a set half swapped in. True when held."""
    while frame is not None:
        if frame.f_code is commit_set.__code__:
            _HELD_INTERRUPT.append(True)
            return True
        frame = frame.f_back
    return False


def _commit(pairs) -> None:
    import json

    # absolute (mkstemp names its files so): a relative output is beside its temporary too
    pairs = [(Path(os.path.abspath(t)), Path(os.path.abspath(p))) for t, p in pairs]
    if not pairs:
        return
    _before_rename([(path, tmp) for tmp, path in pairs])
    _step("record updated", pairs[0][1].parent)
    folders = {}
    for tmp, path in pairs:
        if tmp.parent != path.parent:
            raise ValueError(f"{tmp} is not beside {path}")
        folders.setdefault(path.parent, []).append([tmp.name, path.name])
    for folder, names in folders.items():
        atomic_write_text(folder / JOURNAL, json.dumps({"renames": names}) + "\n",
                          alone=True, name=JOURNAL)
    _step("journal written", pairs[0][1].parent)
    for tmp, path in pairs:
        os.replace(tmp, path)
        _step("file in place", path.parent)
    for folder in folders:
        fsync_dir(folder)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(folder / JOURNAL)
        _step("journal removed", folder)


def atomic_write_bytes(path, data: bytes, *, alone: bool = False, name=None,
                       durable: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (``durable``: see :func:`atomic_path`)."""
    if name is not None:  # a temporary's own name (the journal): written without sweeping
        fd, tmp = tempfile.mkstemp(prefix=".gazeshare-commit.", suffix=TEMP_MARK,
                                   dir=Path(path).parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        return
    with atomic_path(path, alone=alone, durable=durable) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def atomic_write_text(path, text: str, encoding="utf-8", *, alone: bool = False,
                      name=None, durable: bool = True) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8, ``\\n`` line ends; ``durable``: see
    :func:`atomic_path`)."""
    atomic_write_bytes(path, text.encode(encoding), alone=alone, name=name, durable=durable)


def fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _fsync_tree(folder: Path) -> None:
    """fsync every file and folder under ``folder`` (before it is renamed into place)."""
    for root, dirs, files in os.walk(folder):
        for name in files:
            with contextlib.suppress(OSError):
                fd = os.open(os.path.join(root, name), os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        fsync_dir(Path(root))


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> None:
    """Swap two paths in one step (Linux ``renameat2(RENAME_EXCHANGE)``); OSError if the
    system or the filesystem cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        raise OSError(errno.ENOSYS, "renameat2 is not available") from None
    fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err), str(a), None, str(b))


def swap_in_dir(tmp, target, *, durable: bool = True) -> None:
    """Put the complete folder ``tmp`` at ``target``, replacing what is there.

    Crash-safe at every instant: where the system can exchange two names in one step
    (Linux), ``target`` is the old folder until the exchange and the new one after it;
    elsewhere the old folder is renamed aside (``OLD_MARK``) for the moment between two
    renames, and a run that finds ``target`` missing puts it back (:func:`sweep_stale`).
    The old folder is removed last.
    """
    tmp, target = Path(tmp), Path(target)
    if durable:
        _fsync_tree(tmp)
    _step("new folder complete", target.parent)
    _before_rename([(target, tmp)])
    _step("record updated", target.parent)
    if not os.path.lexists(target):
        os.rename(tmp, target)
        _step("new folder in place", target.parent)
        fsync_dir(target.parent)
        return
    try:
        _exchange(tmp, target)
        old = tmp  # the exchange left the old output at the temporary name
    except OSError as exc:
        if exc.errno not in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EPERM,
                             errno.EXDEV):
            raise
        old = target.parent / f"{tmp.name}{OLD_MARK[len(TEMP_MARK):]}"
        os.rename(target, old)
        _step("old folder aside", target.parent)
        try:
            os.rename(tmp, target)
        except BaseException:
            os.rename(old, target)
            raise
    _step("new folder in place", target.parent)
    fsync_dir(target.parent)
    shutil.rmtree(old, ignore_errors=True)
    _step("old folder removed", target.parent)
