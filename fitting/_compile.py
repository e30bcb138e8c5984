"""Calling the batched solve function: an on-disk ``jax.export`` cache and device sharding.

:func:`call` runs a jitted function of arrays whose leading axis is the unit axis
(the share solver's :func:`gazeshare.fitting._solver.solve_scheduled`, the batched
prediction) in one of two ways:

- **One device, cache on** (:func:`set_export_dir`, which
  :func:`gazeshare.fitting._api.enable_compile_cache` calls for the CLI): the
  function is traced and lowered once per *key* and the lowered program is kept
  on disk as a ``jax.export`` artifact. A later process deserialises it instead
  of tracing the solver again (tracing is what JAX's persistent compilation
  cache does not cover); the compile step that follows hits that compilation
  cache. On the default device the program compiled from it is kept as well
  (``.jaxexec``, :mod:`jax.experimental.serialize_executable`), and a later
  process loads that executable as it is: no MLIR module is built and hashed
  for the compilation cache's key. The key is the function's name, the static
  options, the padded shapes and dtypes of the arguments, the JAX/jaxlib
  versions, the backend and a hash of the gazeshare source files the function
  is built from, so an edited solver, another JAX or another shape never meets
  a stale artifact. Results are the same as without the cache: the artifact
  *is* the traced program, and the executable the one compiled from it.
- **Several devices** (``jax.devices()``, e.g. several GPUs, or
  ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` on a CPU host): the
  unit axis is sharded over a 1-D :class:`jax.sharding.Mesh` (axis ``"units"``)
  and XLA partitions the vmapped solve; every unit is still solved by the same
  arithmetic, so the results equal a one-device run. A leading axis that does
  not divide by the device count runs on one device.

:func:`devices` limits the devices used (a context manager; the default is all
of ``jax.devices()``); :func:`unit_multiple` is the count the caller pads its
unit axis to so that chunks shard evenly.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import threading
from pathlib import Path

_EXPORT_DIR: Path | None = None
_MEMO: dict = {}  # key -> the jitted call of the exported program
_PROGRAMS: dict = {}  # key -> its compiled :class:`_Program` on the default device
_DEVICES = None  # None: all of jax.devices()
_SOURCE_HASH = None
_TRACE_LOCK = threading.Lock()  # one thread traces and exports a program; the others wait
_KEY_LOCKS: dict = {}  # key -> the lock of its program's loading and first compile
_POOL = None  # the threads of call_all (created on first use)
last_call = {}
"""What the latest :func:`call` did: ``{"name", "devices", "export"}``, export one of
``"memory"``/``"disk"`` (exported program found), ``"miss"`` (traced and saved now) or
``"off"`` (for tests and benchmarks)."""
export_counts = {"memory": 0, "disk": 0, "miss": 0, "off": 0}
"""How often each of those happened in this process."""


def set_export_dir(path) -> Path | None:
    """Keep exported (traced and lowered) programs under ``path``; None turns it off."""
    global _EXPORT_DIR
    _EXPORT_DIR = None if path is None else Path(path)
    return _EXPORT_DIR


@contextlib.contextmanager
def devices(devs):
    """Solve on ``devs`` only (a list of :class:`jax.Device`, e.g. ``jax.devices()[:1]``)."""
    global _DEVICES
    old = _DEVICES
    _DEVICES = list(devs) if devs is not None else None
    try:
        yield
    finally:
        _DEVICES = old


solve_devices = devices  # the public name (gazeshare.fitting.solve_devices)


def _devices():
    import jax

    return list(_DEVICES) if _DEVICES is not None else jax.devices()


def unit_multiple() -> int:
    """Number of devices the unit axis is sharded over (pad chunks to a multiple of it)."""
    return len(_devices())


_NOT_TRACED = {"_report.py", "_output.py", "_api.py", "_validate.py", "_tables.py", "_quantiles.py",
               "_draw.py", "_goodness.py", "_groups.py", "_numeric.py", "_identify.py",
               "_share_fit.py", "_uncertainty.py", "_pooling.py", "_population.py",
               "_profile.py", "_units.py", "_batch_solver.py", "_starts.py",
               "_figures.py", "_transition_figure.py", "_paramfile.py", "_bvh.py",
               "_eye_range_fit.py", "_model_report.py", "_blinks.py", "_truth.py",
               "_compile.py"}
"""Files of fitting/ and model/ that no cached function is built from (editing them keeps
the cache); any other file there, a new one included, is part of the key."""


def _source_hash() -> str:
    """Hash of the source files the solvers may be built from (fitting/ and model/)."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        import importlib.util

        h = hashlib.sha256()
        roots = [Path(__file__).parent]
        spec = importlib.util.find_spec("gazeshare.model")
        roots += [Path(p) for p in (spec.submodule_search_locations or [])]
        for root in roots:
            for f in sorted(root.glob("*.py")):
                if f.name in _NOT_TRACED:
                    continue
                h.update(f.name.encode())
                h.update(f.read_bytes())
        _SOURCE_HASH = h.hexdigest()[:16]
    return _SOURCE_HASH


def host_arrays(arrs):
    """``arrs`` (numpy arrays) as the numpy arrays JAX would make of them: each in its
    canonical dtype (float64 -> float32 unless x64 is on), C-contiguous.

    A jitted call takes them as they are and copies them to the device; the same
    values as ``jnp.asarray`` gives (a round-to-nearest cast), without the per-shape
    conversion program ``jnp.asarray`` compiles and dispatches for every new shape
    (with a warm cache those conversions were most of a small study's profile
    intervals)."""
    import jax
    import numpy as np

    canon = jax.dtypes.canonicalize_dtype
    conv = lambda a: np.ascontiguousarray(a, dtype=canon(np.asarray(a).dtype))  # noqa: E731
    if isinstance(arrs, dict):
        return {k: conv(a) for k, a in arrs.items()}
    return [conv(a) for a in arrs]


def fetch(outs):
    """``outs`` (pytrees of JAX arrays) as numpy: every copy to the host started before
    the first is waited for (one ``jax.device_get``)."""
    import jax

    return jax.device_get(outs)


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def call_all(name, fn, calls, *, static=None, per_device=None) -> list:
    """``fetch(call(name, fn, args, ...))`` of every ``args`` in ``calls``, in order.

    On one CPU device the calls run on a pool of threads, one per core: XLA's CPU client
    runs a program of a chunk's size on the thread that calls it, so calls made one after
    the other use one core. Each call's arithmetic is the same on any thread, so the
    results are identical to a sequential run. The first call runs alone, so a program
    is traced and compiled once. Elsewhere (accelerators, several devices) calls are
    dispatched asynchronously already and go one after the other."""
    global _POOL
    import jax

    calls = list(calls)
    run = lambda args: fetch(call(name, fn, args, static=static, per_device=per_device))  # noqa: E731
    threads = min(_cores(), len(calls))
    if threads < 2 or len(_devices()) > 1 or jax.default_backend() != "cpu":
        return fetch([call(name, fn, a, static=static, per_device=per_device) for a in calls])
    first = run(calls[0])
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        _POOL = ThreadPoolExecutor(_cores(), thread_name_prefix="gazeshare-solve")
    futures = [_POOL.submit(run, args) for args in calls[1:]]
    try:
        return [first] + [f.result() for f in futures]
    except BaseException:
        # an error or Ctrl-C: the calls not started yet are dropped, not run to the end
        for f in futures:
            f.cancel()
        raise


@functools.lru_cache(maxsize=None)
def _versions():
    from importlib.metadata import version

    import jax

    return jax.__version__, version("jaxlib")


def _key(name, static, args):
    import jax

    leaves, tree = jax.tree_util.tree_flatten(args)
    shapes = ";".join(f"{tuple(x.shape)}:{x.dtype}" for x in leaves)
    text = "|".join([name, repr(static), str(tree), shapes, *_versions(),
                     jax.default_backend(),
                     str(bool(jax.config.jax_enable_x64)), _source_hash()])
    return f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:24]}"


def _exported(name, fn, static, args, default_device):
    """The program for ``args``' shapes: where the arguments are on the default device, a
    :class:`_Program` (its compiled executable from disk, or compiled on its first call
    and kept); elsewhere the jitted call of the exported program (disk, or traced now)."""
    from gazeshare._optional import require

    # jax.export's serialisation format; without it the solver is traced (no cache)
    require("flatbuffers", "the calibration solver cache")
    key = _key(name, sorted(static.items()), args)
    if not default_device:
        return _exported_call(key, name, fn, static, args)
    prog = _PROGRAMS.get(key)
    if prog is not None:
        return prog, "memory"
    # one thread makes each program; threads that want others load theirs at the same time
    with _key_lock(key):
        prog = _PROGRAMS.get(key)
        if prog is not None:
            return prog, "memory"
        loaded = _load_executable(key)
        how = "disk" if loaded is not None else _exported_call(key, name, fn, static, args)[1]
        prog = _Program(key, _specs(args), loaded,
                        lambda: _exported_call(key, name, fn, static, args)[0])
        _PROGRAMS[key] = prog
        return prog, how


def _key_lock(key) -> threading.Lock:
    """The lock of one program's key (made on first use)."""
    with _TRACE_LOCK:
        return _KEY_LOCKS.setdefault(key, threading.Lock())


def _specs(args):
    import jax

    return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), args)


class _Program:
    """A compiled executable of an exported program, called as the jitted call it comes
    from. Loaded from disk, or compiled on the first call (under its key's lock, not the
    trace lock, so two threads compile two programs at once) and then kept on disk. An
    argument of another type than it was compiled for goes to the jitted call instead."""

    def __init__(self, key, specs, compiled, jitted):
        """``jitted``: gives the exported program's jitted call (kept in memory once made)."""
        self._key, self._specs, self._compiled, self._jit = key, specs, compiled, jitted

    def __call__(self, *args):
        if self._compiled is None:
            with _key_lock(self._key):  # two threads' first calls compile it once
                if self._compiled is None:
                    self._compiled = self._compile()
        try:
            return self._compiled(*args)
        except TypeError:  # e.g. a weakly typed scalar: the jitted call takes it
            return self._jit()(*args)

    def _compile(self):
        hits = _cache_hits()
        compiled = self._jit().lower(*self._specs).compile()
        if _cache_hits() == hits:
            # only an executable compiled now: one JAX's compilation cache gave back
            # serialises without its kernels (its next load fails when it runs)
            _save_executable(self._key, compiled)
        return compiled


def _executable_path(key) -> Path:
    return _EXPORT_DIR / f"{key}-{_host_tag()}.jaxexec"


@functools.lru_cache(maxsize=None)
def _host_tag() -> str:
    """What native code is compiled for beyond the exported program's key: the XLA flags
    and this processor's instruction set (a cache folder shared by machines of another
    kind, or used with other flags, then holds one executable per kind)."""
    import platform

    cpu = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            cpu = next((line for line in fh if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    text = "|".join([os.environ.get("XLA_FLAGS", ""), platform.machine(), platform.processor(),
                     " ".join(sorted(cpu.split(":", 1)[-1].split()))])
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _load_executable(key):
    """The executable kept for ``key``, loaded; None if there is none or it is unreadable.

    Loading it skips what a cache hit of JAX's own compilation cache costs first: turning
    the exported program into an MLIR module and hashing it for the cache key. The file
    is this user's cache, trusted as JAX's own compilation cache is (both hold native
    code)."""
    import pickle

    import jax
    from jax.experimental import serialize_executable

    path = _executable_path(key)
    if not path.is_file():
        return None
    try:
        _native_kernels_ready()
        payload, in_tree, out_tree = pickle.loads(path.read_bytes())
        # compiled for the default device alone (not every device of the backend)
        return serialize_executable.deserialize_and_load(
            payload, in_tree, out_tree, execution_devices=jax.devices()[:1])
    except Exception:  # noqa: BLE001 - a damaged or foreign file: compiled again
        try:
            path.unlink()
        except OSError:
            pass
        return None


_HITS = threading.local()


def _cache_hits() -> int:
    """How many programs JAX's compilation cache has given back on this thread so far."""
    _watch_cache_hits()
    return getattr(_HITS, "n", 0)


@functools.lru_cache(maxsize=None)
def _watch_cache_hits() -> None:
    import jax.monitoring

    def count(event, **_):
        if event == "/jax/compilation_cache/cache_hits":
            _HITS.n = getattr(_HITS, "n", 0) + 1

    jax.monitoring.register_event_listener(count)


@functools.lru_cache(maxsize=None)
def _native_kernels_ready() -> None:
    """Make the CPU's LAPACK kernels callable before an executable that calls them is loaded.

    jaxlib finds its LAPACK functions (scipy's) when a program with a linear solve is
    lowered; a loaded executable is not lowered, and its first Cholesky factorisation
    would call a null pointer. jaxlib's set-up is called as lowering calls it (or, where
    JAX no longer has it there, one small factorisation is lowered)."""
    try:
        from jax._src.lax.linalg import initialize_lapack  # what that lowering calls
    except ImportError:
        import jax
        import numpy as np

        jax.jit(jax.lax.linalg.cholesky).lower(jax.ShapeDtypeStruct((2, 2), np.float32))
    else:
        initialize_lapack()


def _save_executable(key, compiled) -> None:
    import pickle

    from jax.experimental import serialize_executable

    try:
        blob = pickle.dumps(serialize_executable.serialize(compiled),
                            protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # noqa: BLE001 - not serialisable here: the next run compiles
        return
    _keep(_executable_path(key), blob)


def _keep(path: Path, blob: bytes) -> None:
    """Put a cache file in place whole (a name of this process's first, then a rename, so
    that processes writing the same file at once never mix); no fsync: a cache file lost
    in a crash is made again. A folder that cannot be written costs the next run a trace
    or a compile, never an error."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(blob)
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass


def _exported_call(key, name, fn, static, args):
    """``(jax.jit(exported.call), how)`` for ``args``' shapes: the exported program from
    memory, from disk, or traced and saved now (one thread at a time)."""
    with _TRACE_LOCK:
        hit = _MEMO.get(key)
        if hit is not None:
            return hit, "memory"
        call, how = _export(key, name, fn, static, args)
        _MEMO[key] = call
        return call, how


def _export(key, name, fn, static, args):
    """The exported program's jitted call, and whether it came from ``"disk"`` or was
    traced now (``"miss"``, saved for later processes)."""
    import jax
    from jax import export

    path = _EXPORT_DIR / f"{key}.jaxexport"
    exp = None
    how = "disk"
    if path.is_file():
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 - a damaged artifact is traced again
            exp = None
    if exp is None:
        how = "miss"
        exp = export.export(jax.jit(functools.partial(fn, **static)))(*_specs(args))
        blob = exp.serialize()
        # run what later processes will read back: the same module, so the same key in
        # the persistent compilation cache (a fresh export lowers with other metadata)
        exp = export.deserialize(blob)
        _keep(path, blob)
    return jax.jit(_named_call(exp, key)), how


def _named_call(exp, key):
    """``exp.call`` under a name of ``key``. The name is the compiled module's, which JAX's
    compilation cache hashes: a new key (another gazeshare source, the same program) then
    misses that cache and compiles, and a program compiled, unlike one that cache gives
    back, can be kept as an executable (:class:`_Program`). Without it, a program whose
    sources changed only in their comments would take the cache-hit path on every run."""
    def call(*args):
        return exp.call(*args)

    call.__name__ = call.__qualname__ = key.replace("-", "_")
    return call


def call(name, fn, args, *, static=None, per_device=None):
    """``fn(*args, **static)`` for ``args`` (a tuple of pytrees of arrays, leading unit axis).

    ``fn``: a jitted function (``jax.jit``, with the keys of ``static`` among its
    ``static_argnames``); ``static``: hashable settings with a deterministic
    ``repr`` (part of the cache key). ``per_device``: the number of units each
    device takes; the leading axis is sharded when it is ``per_device`` times the
    device count (default: whenever it divides by the device count). Returns
    ``fn``'s outputs as JAX arrays (sharded over the devices when they were).
    """
    import jax

    static = dict(static or {})
    devs = _devices()
    leaves = jax.tree_util.tree_leaves(args)
    n_lead = leaves[0].shape[0] if leaves and leaves[0].ndim else 0
    d = len(devs)
    if d > 1 and n_lead and n_lead % d == 0 and (per_device is None
                                                 or n_lead == per_device * d):
        return _sharded(name, fn, static, args, devs, n_lead)
    if _DEVICES is not None:
        args = jax.device_put(args, devs[0])
    single, how = _single(name, fn, static, args, devs[0] == jax.devices()[0])
    last_call.update(name=name, devices=1, export=how)
    export_counts[how] += 1
    return single(*args)


def _single(name, fn, static, args, default_device=False):
    """The one-device callable for ``args``' shapes: the cached program when the cache is
    on (see :data:`last_call`; a compiled executable where the arguments are on the
    default device), else ``fn`` itself (``"off"``)."""
    if _EXPORT_DIR is not None:
        try:
            return _exported(name, fn, static, args, default_device)
        except Exception:  # noqa: BLE001 - e.g. a primitive jax.export cannot serialise
            pass
    return functools.partial(fn, **static), "off"


def _sharded(name, fn, static, args, devs, n_lead):
    """Shard the unit axis over a 1-D :class:`jax.sharding.Mesh` of ``devs`` and run, on
    each device, the one-device program on that device's block of units.

    The calls are dispatched asynchronously, so the devices work at the same time;
    every device runs exactly the program a one-device call of ``n_lead / len(devs)``
    units runs (an SPMD-partitioned program is compiled differently and can round
    differently), so the results are identical to one device's. The outputs are
    global arrays sharded over the same mesh; under ``jax.distributed`` each process
    computes the blocks of its own devices and the blocks are gathered.
    """
    import jax
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devs), ("units",))
    rows = NamedSharding(mesh, PartitionSpec("units"))
    whole = NamedSharding(mesh, PartitionSpec())
    placed = jax.tree_util.tree_map(
        lambda x: jax.device_put(x, rows if x.ndim and x.shape[0] == n_lead else whole), args)
    local = [dv for dv in mesh.devices.flat if dv.process_index == jax.process_index()]

    def block(x, dv):
        return next(s.data for s in x.addressable_shards if s.device == dv)

    outs, how = [], "off"
    for dv in local:
        part = jax.tree_util.tree_map(lambda x: block(x, dv), placed)
        single, how = _single(name, fn, static, part)
        export_counts[how] += 1
        outs.append(single(*part))  # dispatched; runs while the next device is fed
    leaves0, tree = jax.tree_util.tree_flatten(outs[0])
    per = [jax.tree_util.tree_leaves(o) for o in outs]
    glob = [jax.make_array_from_single_device_arrays((n_lead,) + leaf.shape[1:], rows,
                                                     [p[k] for p in per])
            for k, leaf in enumerate(leaves0)]
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        glob = [multihost_utils.process_allgather(g, tiled=True) for g in glob]
    last_call.update(name=name, devices=len(devs), export=how)
    return jax.tree_util.tree_unflatten(tree, glob)
