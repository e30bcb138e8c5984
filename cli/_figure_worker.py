"""A figure worker: the calibration report's figures drawn in two other processes.

``gazeshare calibrate`` starts one (:func:`start`) before it imports JAX: the worker
imports matplotlib while the main process loads the table and fits, then forks a
second drawing process (matplotlib already imported), and each builds the empty
figures of the kinds it draws (:data:`ROUTE`, :func:`gazeshare.fitting._draw.prebuild`).
The calibration library takes :meth:`FigureWorker.render` as its ``render`` callable
(:func:`gazeshare.fitting._report.render_figures`): once the fit is done it sends each
figure's payload to its drawing process and goes on with the group statistics and the tables; the two draw at the
same time (on a machine with a free core the main process only waits for the slower
half), each leaving its PNGs in a private temporary folder, and the main process
writes the files into the output folder (atomically, as before). The drawing code is
the in-process one (:mod:`gazeshare.fitting._draw`), so the files are byte-for-byte
the same; on a machine with one core the work is the same too, only not overlapped.

Used only where it is safe and cheap: a ``fork`` start (Linux), in a process that has
not imported JAX yet (a forked JAX runtime can deadlock). Anything else, or
``GAZESHARE_FIGURE_WORKER=off``, draws in-process. If the second process cannot be
forked the first draws everything; if a drawing process fails or dies, the figure is
drawn again in-process, so an error is reported as it would have been without a
worker.
"""

from __future__ import annotations

import os
import sys


ROUTE = {"share": 0, "residuals": 0, "timecourse": 0, "breakpoints": 1, "groups": 1,
         "share_models": 1}
"""Which of the two drawing processes draws each kind of figure (any other: the first).
Each takes about half of the drawing: the first the two share figures, the residuals and
the time course; the second the breakpoints, the share-model figure (the slowest one,
which comes after the model selection) and the group figure (which comes after the group
statistics)."""


def _close_all(conns):
    for c in conns:
        try:
            c.close()
        except OSError:
            pass


def _main_process(drawer_conns, parents, folder):
    """The first drawing process: imports matplotlib, forks the second one (which then
    has it imported too), and serves its own connection. Where the fork fails it serves
    both connections itself."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    _close_all(parents)  # the main process's ends: their EOF tells a drawer it is gone
    first, second = drawer_conns
    try:
        from gazeshare.fitting import _draw

        _draw.preload()
        try:
            pid = os.fork()
        except OSError:
            pid = None
        if pid == 0:  # the second drawing process
            try:
                first.close()
                _serve([second], folder, [k for k, r in ROUTE.items() if r == 1])
            finally:
                os._exit(0)
        if pid is None:
            _serve([first, second], folder, list(ROUTE))
            return
        second.close()
        _serve([first], folder, [k for k, r in ROUTE.items() if r == 0])
        _reap(pid)
    finally:
        _close_all(drawer_conns)


def _reap(pid, timeout=5.0):
    import signal
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            done, _ = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            return
        if done:
            return
        time.sleep(0.01)
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (OSError, ChildProcessError):
        pass


def _serve(conns, folder, kinds):
    """Draw the jobs that come on ``conns`` until each has sent None or closed; the
    layouts of ``kinds`` are built first, while the main process still fits."""
    import pickle
    from multiprocessing.connection import wait

    from gazeshare.fitting import _draw

    _draw.prebuild(kinds)
    open_conns = list(conns)
    while open_conns:
        for conn in wait(open_conns):
            try:
                job = conn.recv()
            except (EOFError, OSError):  # the main process went away
                job = None
            if job is None:
                open_conns.remove(conn)
                continue
            name, job_path = job
            try:
                with open(job_path, "rb") as fh:
                    kind, data = pickle.load(fh)
                os.unlink(job_path)
                # a file, not the pipe: a PNG larger than the pipe's buffer would wait
                # for the main process to read it before the next figure is drawn
                path = os.path.join(folder, name)
                with open(path, "wb") as fh:
                    fh.write(_draw.png_bytes(_draw.render(kind, data)))
            except Exception as exc:  # noqa: BLE001 - redrawn in-process, which reports it
                reply = (name, False, repr(exc))
            else:
                reply = (name, True, path)
            try:
                conn.send(reply)
            except OSError:
                open_conns.remove(conn)


class FigureWorker:
    """Draws figure payloads in two forked processes; see the module doc."""

    def __init__(self):
        import multiprocessing
        import tempfile

        ctx = multiprocessing.get_context("fork")
        self._folder = tempfile.mkdtemp(prefix="gazeshare-figures-")
        pairs = [ctx.Pipe() for _ in range(2)]
        self._conns = [a for a, _ in pairs]
        children = [b for _, b in pairs]
        self._proc = ctx.Process(target=_main_process,
                                 args=(children, self._conns, self._folder),
                                 daemon=True, name="gazeshare-figures")
        self._proc.start()
        _close_all(children)
        self.submitted = {}  # name -> (kind, payload), until fetched
        self._sent = {}  # name -> index of the drawing process it went to
        self._done = {}  # name -> the worker's PNG file, or None (failed in the worker)
        self._alive = [True, True]

    def submit(self, name, kind, data) -> None:
        import pickle

        self.submitted[name] = (kind, data)
        i = ROUTE.get(kind, 0)
        if self._alive[i]:
            try:
                # the payload as a file and only its name through the pipe: a payload
                # larger than the pipe's buffer would hold this process until the worker
                # reads it (it may still be importing matplotlib, or drawing)
                job = os.path.join(self._folder, f"{name}.job")
                with open(job, "wb") as fh:
                    pickle.dump((kind, data), fh, protocol=pickle.HIGHEST_PROTOCOL)
                self._conns[i].send((name, job))
                self._sent[name] = i
                return
            except (OSError, EOFError, ValueError, pickle.PicklingError):
                self._alive[i] = False
        self._done[name] = None

    def render(self, name, kind, data):
        """The library's ``render`` callable (:func:`gazeshare.fitting._report.render_figures`):
        the figure goes to its drawing process now; the returned callable gives its PNG."""
        self.submit(name, kind, data)
        return lambda: self.fetch(name)

    def fetch(self, name) -> bytes:
        """The PNG of a submitted figure (drawn in-process if the worker could not)."""
        i = self._sent.pop(name, None)
        while i is not None and name not in self._done and self._alive[i]:
            try:
                got, ok, data = self._conns[i].recv()
            except (OSError, EOFError):
                self._alive[i] = False
                break
            self._done[got] = data if ok else None
        path = self._done.pop(name, None)
        kind, data = self.submitted.pop(name)
        png = None
        if path is not None:
            try:
                with open(path, "rb") as fh:
                    png = fh.read()
                os.unlink(path)
            except OSError:
                png = None
        if png is None:
            from gazeshare.fitting import _draw

            png = _draw.png_bytes(_draw.render(kind, data))
        return png

    def close(self) -> None:
        for i, conn in enumerate(self._conns):
            if self._alive[i]:
                try:
                    conn.send(None)
                except (OSError, EOFError, ValueError):
                    pass
            conn.close()
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5)
        self._alive = [False, False]
        import shutil

        shutil.rmtree(self._folder, ignore_errors=True)


def start():
    """A :class:`FigureWorker`, or None where one is not used (see the module doc)."""
    if os.environ.get("GAZESHARE_FIGURE_WORKER", "").lower() in ("off", "0", "no", "none"):
        return None
    if "jax" in sys.modules or not sys.platform.startswith("linux"):
        return None
    try:
        return FigureWorker()
    except (OSError, ValueError, ImportError):  # no fork, no pipes: draw in-process
        return None
