"""``gazeshare`` entry point: one sub-command per verb.

Each verb lives in ``gazeshare.cli._<verb>`` with ``configure(parser)`` and
``run(args) -> int``. The shell turns :class:`gazeshare.errors.InputError`
(and every ``OSError``) into one line on stderr and exit code 1; usage errors
exit 2 (argparse).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# verb -> (module, one-line help)
VERBS = {
    "synth": ("_synth", "generate a synthetic cohort with known truth"),
    "calibrate": ("_calibrate", "fit share ratios and timing to measured angles"),
    "validate": ("_validate", "check a parameter file and compare it with the paper"),
    "run": ("_run", "drive a character from a cue log or live sensors"),
    "demo": ("_demo", "the paper's weapon-shop scene, with and without reactive attention"),
    "figures": ("_figures", "draw the paper's fig. 5/6 share curves (and fig. 7)"),
    "import": ("_import", "import BVH, Pupil Labs, Salient360 or XDF recordings to tables"),
    "view": ("_view", "watch the character in the browser: replays and the share-model explorer"),
}


def _load(verb):
    return importlib.import_module(f"gazeshare.cli.{VERBS[verb][0]}")


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line on stderr (exit 2), pointing at --help."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser(verbs=None) -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gazeshare",
        description="Reactive attention for CG characters: eye/head/torso share ratios "
        "(Hoshino & Mori), calibration, and a real-time controller.",
    )
    from gazeshare import __version__

    parser.add_argument("--version", action="version", version=f"gazeshare {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    parser.verb_parsers = {}
    for verb in verbs or VERBS:
        help_text = VERBS[verb][1]
        p = sub.add_parser(verb, help=help_text, description=help_text)
        parser.verb_parsers[verb] = p
        if verbs:
            _load(verb).configure(p)
        else:  # the top-level help imports no verb module
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


# third-party loggers whose records reach the user only at WARNING and above
LIBRARY_LOGGERS = ("pyxdf", "pylsl", "soundfile", "matplotlib", "PIL")


class _OneLine(logging.Formatter):
    """``gazeshare VERB: warning: <library>: <message>``, one line, never a traceback.

    A library's record is a warning for us whatever its level (our own error line, if
    any, comes last); the same text is printed once.
    """

    def __init__(self, verb):
        super().__init__()
        self.verb = verb

    def format(self, record):
        from gazeshare._io import clip, warning_text

        name, text = warning_text(record)
        return f"gazeshare {self.verb}: warning: {name}: {clip(text, 200)}"


def _flush_out(held) -> None:
    """Print the held warnings of a command that succeeded, one line each."""
    for record in held.records:
        print(held.format(record), file=sys.stderr)
    held.records.clear()


class _Once(logging.Filter):
    def __init__(self):
        super().__init__()
        self.seen = set()

    def filter(self, record):
        key = (record.name, str(record.msg)[:200])
        if key in self.seen:
            return False
        self.seen.add(key)
        return True


def _route_library_logs(verb, *, hold: bool = True):
    """Library logs (pyxdf, pylsl ...) and Python warnings (numpy's on damaged data) go
    through our logging: WARNING and above, one line each, each text once. Held until the
    command ends (``hold``; see :class:`gazeshare._io.HeldWarnings`), else printed as they
    come."""
    from gazeshare._io import HeldWarnings

    if hold:
        handler = HeldWarnings(_OneLine(verb))
    else:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(_OneLine(verb))
        handler.setLevel(logging.WARNING)
    handler.addFilter(_Once())
    logging.captureWarnings(True)
    for name in (*LIBRARY_LOGGERS, "py.warnings"):
        log = logging.getLogger(name)
        log.handlers[:] = [handler]
        log.setLevel(logging.WARNING)
        log.propagate = False
    return handler


class _Interrupt:
    """Ctrl-C (SIGINT) as one KeyboardInterrupt that always reaches :func:`main`.

    Python raises a signal's exception in whatever code runs at that instant: inside a
    garbage-collection callback (JAX's) or a ``__del__`` it is printed as "Exception
    ignored" and swallowed, and the command would go on and exit 0; inside an import it can
    leave a native extension (jaxlib) half initialised, and the process may then crash
    (SIGSEGV) instead of saying "interrupted". In both places the handler raises nothing and
    delivers the signal again a moment later, until it lands outside them. Inside the
    renames of an output set the interrupt is raised once they are done (it would leave the
    set half swapped in).
    Once raised, further Ctrl-Cs are ignored, so that the clean-up of temporaries the
    interrupt starts is not itself cut short.
    """

    def __init__(self):
        self.raised = False
        self.deferred = False  # a Ctrl-C came inside an import or a callback: delivered later

    def __call__(self, signum, frame):
        if self.raised:
            return
        if _held_by_commit(frame):
            self.raised = True  # raised by the commit, once its renames are done
            return
        if _in_callback(frame) or _in_import(frame):
            import threading

            self.deferred = True

            timer = threading.Timer(0.05, _send_sigint)
            timer.daemon = True
            timer.start()
            return
        self.raised = True
        raise KeyboardInterrupt


def _send_sigint():
    import os
    import signal

    os.kill(os.getpid(), signal.SIGINT)


def _in_import(frame) -> bool:
    """Whether ``frame`` runs inside the import machinery (a module being loaded)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib._bootstrap"):
            return True
        frame = frame.f_back
    return False


def _held_by_commit(frame) -> bool:
    """Whether ``frame`` runs inside the renames of an output set, which then raise the
    interrupt when done (nothing is imported in a signal handler: without gazeshare._io
    loaded, or while it loads, no set is being renamed)."""
    hold = getattr(sys.modules.get("gazeshare._io"), "hold_interrupt", None)
    return hold is not None and hold(frame)


def _in_callback(frame) -> bool:
    """Whether ``frame`` runs inside code whose exceptions Python swallows."""
    import gc

    names = {"__del__", *(getattr(cb, "__name__", "") for cb in gc.callbacks)}
    while frame is not None:
        if frame.f_code.co_name in names:
            return True
        frame = frame.f_back
    return False


_QUICK_EXIT = frozenset({"calibrate", "validate", "synth", "import", "figures"})
"""Verbs whose installed command leaves without the interpreter's teardown (see
:func:`main`): they hold no device, socket or sound stream open at the end."""


def main(argv=None) -> int:
    """Run one command line; returns the exit code (0, 1 bad input, 2 usage, 130 Ctrl-C)."""
    import signal
    import threading

    real = argv is None  # the installed command, not a caller in Python (tests, benchmarks)
    interrupt = _Interrupt()
    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGINT, interrupt)
    verb = None
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        verb = next((a for a in argv if not a.startswith("-")), None)
        try:
            rc = _main(argv, verb)
        except Exception:
            # an interrupt inside a C extension's import (numpy's) comes back as another
            # error (ImportError), and one that reached the import machinery's own locks as
            # a KeyError from importlib: after a Ctrl-C it is still the interrupt
            if not (interrupt.raised or interrupt.deferred):
                raise
            raise KeyboardInterrupt from None
    except KeyboardInterrupt:
        interrupt.raised = True
        name = f"gazeshare {verb}" if verb in VERBS else "gazeshare"
        print(f"{name}: interrupted", file=sys.stderr, flush=True)
        rc = 130
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    if real and (rc == 130 or verb in _QUICK_EXIT):
        # Leave now, without the interpreter's teardown: after an interrupt the clean-up ran
        # while it unwound, and the teardown could race native threads (XLA's) that may
        # still be running; after a fit every file is written and closed, and tearing down
        # JAX's and XLA's modules one by one takes a good part of a second.
        import logging
        import os

        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe: nothing more can reach it
                pass
        os._exit(rc)
    return rc


def _main(argv, verb) -> int:
    if verb not in VERBS:
        parser = build_parser()
        if verb is None and not any(a in ("-h", "--help", "--version") for a in argv):
            parser.print_help(sys.stderr)
            return 2
        parser.parse_args(argv)  # prints help/version or a usage error (exit 2)
        return 2
    module = _load(verb)
    parser = build_parser([verb])
    args, extra = parser.parse_known_args(argv)
    if extra:  # said by the verb's parser, so the line points at the verb's own --help
        parser.verb_parsers[verb].error(f"unrecognized arguments: {' '.join(extra)}")
    # a live run's library warnings are news while it runs; the others wait for the end
    held = _route_library_logs(verb, hold=verb not in ("run", "demo", "view"))
    from gazeshare._optional import MissingDependency
    from gazeshare.errors import InputError
    from gazeshare._io import HeldWarnings, one_line, os_error_line

    holding = isinstance(held, HeldWarnings)
    fold = held.fold if holding else (lambda message: message)

    from . import _overwrite

    _overwrite.VERB = verb
    try:
        rc = int(module.run(args) or 0)
        if holding:
            _flush_out(held)
        return rc
    except (InputError, MissingDependency) as exc:
        print(f"gazeshare {verb}: error: {fold(one_line(exc))}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # the reader of our stdout went away (`gazeshare validate p.json | head`): not an error
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as exc:  # any file or socket problem: one line naming the file
        print(f"gazeshare {verb}: error: {fold(os_error_line(exc))}", file=sys.stderr)
        return 1
    finally:
        if holding:
            held.records.clear()
        _overwrite.release_locks()


if __name__ == "__main__":
    sys.exit(main())
