"""The write lock of an output folder: an advisory ``flock`` on ``FOLDER/.gazeshare-lock``.

Protocol (so that two processes never both believe they hold one folder's lock):

- an acquirer opens the lock file (creating it), takes ``flock(LOCK_EX | LOCK_NB)`` and then
  checks that the name still leads to the file it locked (same device and inode). If not, a
  releaser removed that file after this process opened it: the acquirer closes it and tries
  again with the file the name leads to now;
- a releaser removes the lock file *while it still holds the lock*, and only then closes it
  (which unlocks). Whoever locks the removed file afterwards sees that the name leads
  elsewhere (or nowhere) and tries again.

So the lock file exists only while someone writes. The kernel drops the lock of a killed
process (the file stays, and the next acquirer takes it over). The file holds one line
naming the holder, for the refusal of a second writer.
"""

from __future__ import annotations

import contextlib
import errno
import os
import time

LOCK = ".gazeshare-lock"
BRIEF = "briefly: "
"""Starts the holder line of a short hold (a reader finishing a killed writer's output set):
an acquirer waits for it (up to :data:`BRIEF_WAIT_S`) instead of refusing at once."""
BRIEF_WAIT_S = 2.0

_HELD: dict = {}  # real path of a folder -> (the locked file's descriptor, our process id)
_AT_EXIT: list = []


class FolderBusy(Exception):
    """Another process holds the folder's lock; ``holder`` is its line ("" if unknown)."""

    def __init__(self, folder, holder: str):
        super().__init__(f"{folder}: locked by {holder or 'holder unknown'}")
        self.folder, self.holder = folder, holder


def _key(folder) -> str:
    return os.path.realpath(os.path.abspath(folder))


def holds_lock(folder) -> bool:
    """Whether this process holds ``folder``'s lock."""
    return _key(folder) in _HELD


def _holder(fd: int) -> str:
    try:
        return os.pread(fd, 400, 0).decode("utf-8", "replace").strip()
    except OSError:
        return ""


def _same_file(fd: int, path: str) -> bool:
    try:
        now = os.stat(path)
    except FileNotFoundError:
        return False
    mine = os.fstat(fd)
    return (now.st_dev, now.st_ino) == (mine.st_dev, mine.st_ino)


def lock_folder(folder, holder: str) -> bool:
    """Take ``folder``'s lock for this process, writing ``holder`` (one line) into it.

    Returns True when taken now, False when this process held it already. Raises
    :class:`FolderBusy` when another process holds it (after waiting up to
    :data:`BRIEF_WAIT_S` for a holder whose line starts with :data:`BRIEF`), OSError when
    the lock file cannot be created (a read-only folder).
    """
    key = _key(folder)
    if key in _HELD:
        return False
    path = os.path.join(key, LOCK)
    fd = None
    try:
        fd = _open_locked(path, key)
        os.ftruncate(fd, 0)
        os.pwrite(fd, (holder.rstrip("\n") + "\n").encode("utf-8", "replace"), 0)
        if not _HELD and not _AT_EXIT:
            import atexit

            atexit.register(unlock_all)  # a lock a process forgot still goes with its file
            _AT_EXIT.append(unlock_all)
        _HELD[key] = (fd, os.getpid())
    except BaseException:
        # Ctrl-C (or an error) after the file was opened but before the lock was held in
        # _HELD: nothing would remove the file at exit, so drop it here
        if fd is not None and key not in _HELD:
            _drop(fd, path)
        raise
    return True


def _open_locked(path: str, key: str) -> int:
    """The lock file's descriptor, held (flock) by this process; see :func:`lock_folder`."""
    import fcntl

    deadline = None
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BaseException as exc:
            line = _holder(fd) if isinstance(exc, OSError) else ""
            os.close(fd)
            if not isinstance(exc, OSError) or exc.errno not in (
                    errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            if deadline is None:
                deadline = time.monotonic() + BRIEF_WAIT_S
            if not line.startswith(BRIEF) or time.monotonic() > deadline:
                raise FolderBusy(key, line) from None
            time.sleep(0.02)
            continue
        try:
            if _same_file(fd, path):
                return fd
        except BaseException:
            _drop(fd, path)
            raise
        os.close(fd)  # a releaser removed this file after we opened it: take the new one


def _drop(fd: int, path: str) -> None:
    """Remove the lock file this process holds (flock) but never registered, and close it."""
    with contextlib.suppress(OSError):
        if _same_file(fd, path):
            os.unlink(path)
    with contextlib.suppress(OSError):
        os.close(fd)


def unlock_folder(folder) -> None:
    """Drop this process's lock of ``folder`` (the lock file is removed first, still held)."""
    fd, pid = _HELD.pop(_key(folder), (None, None))
    if fd is None:
        return
    if pid == os.getpid():  # a forked child shares the lock: only its taker removes it
        with contextlib.suppress(OSError):
            os.unlink(os.path.join(_key(folder), LOCK))
    with contextlib.suppress(OSError):
        os.close(fd)


def unlock_all() -> None:
    """Drop every lock this process holds."""
    for key in list(_HELD):
        unlock_folder(key)


@contextlib.contextmanager
def folder_locked(folder, holder: str):
    """The folder's lock for the block (kept if this process held it already)."""
    taken = lock_folder(folder, holder)
    try:
        yield
    finally:
        if taken:
            unlock_folder(folder)


def holder_line(verb: str) -> str:
    """``gazeshare VERB, pid N on HOST, since HH:MM:SS``: who holds a lock."""
    import socket

    return (f"gazeshare {verb}, pid {os.getpid()} on {socket.gethostname()}, "
            f"since {time.strftime('%H:%M:%S')}")
