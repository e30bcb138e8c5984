"""A figure worker: the calibration report's figures drawn in a second process.

``gazeshare calibrate`` starts one (:func:`start`) before it imports JAX: the worker
imports matplotlib while the main process loads the table and fits, draws the share
and residual figures as soon as the fit is done (while the main process computes the
group statistics and writes the tables), and leaves each PNG in a private temporary
folder; the main process writes the files into the output folder (atomically, as
before). The
drawing code is the in-process one (:mod:`gazeshare.fitting._draw`), so the files
are byte-for-byte the same; on a machine with one core the work is the same too, only
not overlapped.

Used only where it is safe and cheap: a ``fork`` start (Linux), in a process that has
not imported JAX yet (a forked JAX runtime can deadlock). Anything else, or
``GAZESHARE_FIGURE_WORKER=off``, draws in-process. If the worker fails or dies, the
figure is drawn again in-process, so an error is reported as it would have been
without a worker.
"""

from __future__ import annotations

import os
import sys


def _serve(conn, folder):
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    try:
        import pickle

        from gazeshare.fitting import _draw

        _draw.preload()
        while True:
            try:
                job = conn.recv()
            except EOFError:  # the main process went away
                return
            if job is None:
                return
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
                conn.send((name, False, repr(exc)))
            else:
                conn.send((name, True, path))
    finally:
        conn.close()


class FigureWorker:
    """Draws figure payloads in a forked process; see the module doc."""

    def __init__(self):
        import multiprocessing
        import tempfile

        ctx = multiprocessing.get_context("fork")
        self._folder = tempfile.mkdtemp(prefix="gazeshare-figures-")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self._folder), daemon=True,
                                 name="gazeshare-figures")
        self._proc.start()
        child.close()
        self.submitted = {}  # name -> (kind, payload), until fetched
        self._done = {}  # name -> the worker's PNG file, or None (failed in the worker)
        self._alive = True

    def submit(self, name, kind, data) -> None:
        import pickle

        self.submitted[name] = (kind, data)
        if self._alive:
            try:
                # the payload as a file and only its name through the pipe: a payload
                # larger than the pipe's buffer would hold this process until the worker
                # reads it (it may still be importing matplotlib, or drawing)
                job = os.path.join(self._folder, f"{name}.job")
                with open(job, "wb") as fh:
                    pickle.dump((kind, data), fh, protocol=pickle.HIGHEST_PROTOCOL)
                self._conn.send((name, job))
                return
            except (OSError, EOFError, ValueError, pickle.PicklingError):
                self._alive = False
        self._done[name] = None

    def prefetch(self, result) -> None:
        """Send the figures of the share fit alone (:data:`FIT_FIGURES`)."""
        from gazeshare.fitting._report import FIT_FIGURES, figure_payloads

        for name, kind, data in figure_payloads(result, which=set(FIT_FIGURES)):
            self.submit(name, kind, data)

    def fetch(self, name) -> bytes:
        """The PNG of a submitted figure (drawn in-process if the worker could not)."""
        while name not in self._done and self._alive:
            try:
                got, ok, data = self._conn.recv()
            except (OSError, EOFError):
                self._alive = False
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
        if self._alive:
            try:
                self._conn.send(None)
            except (OSError, EOFError, ValueError):
                pass
        self._conn.close()
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5)
        self._alive = False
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
