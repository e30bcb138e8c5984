"""The on-disk program cache of gazeshare.fitting._compile, on a small jitted function."""

import functools
import threading
import time

import jax
import numpy as np

from gazeshare.fitting import _compile


@functools.partial(jax.jit, static_argnames=("scale",))
def _double(x, scale):
    return x * scale


def test_two_threads_first_calls_of_one_program_make_and_compile_it_once(tmp_path, monkeypatch):
    """Two threads calling a program neither has compiled get one program, compiled once
    (each thread's call used to compile it again)."""
    monkeypatch.setattr(_compile, "_EXPORT_DIR", tmp_path)
    monkeypatch.setattr(_compile, "_PROGRAMS", {})
    monkeypatch.setattr(_compile, "_MEMO", {})
    compiles = []
    load = _compile._load_executable

    def slow_load(key):
        time.sleep(0.3)  # both threads are inside their first call by now
        return load(key)

    def counted_save(key, compiled):
        compiles.append(key)  # called once for each compile (no JAX cache here)

    monkeypatch.setattr(_compile, "_load_executable", slow_load)
    monkeypatch.setattr(_compile, "_save_executable", counted_save)
    x = np.arange(8, dtype=np.float32)
    out = [None, None]

    def run(i):
        out[i] = np.asarray(_compile.call("double", _double, (x,), static={"scale": 3.0}))

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(compiles) == 1
    assert len(_compile._PROGRAMS) == 1
    for o in out:
        np.testing.assert_array_equal(o, 3.0 * x)
