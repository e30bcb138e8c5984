"""Several JAX devices: the share fit sharded over 2 host devices equals the 1-device fit;
a solver read back from the on-disk cache (exported, or compiled for one device) gives
the same fit as the traced one.

Subprocesses (the device count is fixed when JAX starts); the fits are small (20 subjects
x 40 trials, chunks of 8 units).
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

_FIT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from gazeshare.data_synthetic import sample_cohort
    from gazeshare.fitting import check_table, fit_share
    from gazeshare.fitting import _batch_solver, _compile

    _batch_solver.CHUNK_UNITS = 8  # 20 subjects -> 3 chunks of 8: sharded calls and a padded one
    c = sample_cohort(11, 20, 40, endpoints_only=True, yaw_range_deg=(-150, 150))
    table, info = check_table(c.endpoints, "synthetic", csv=False)

    def fit():
        r = fit_share(table, info=info, by="subject", pooling="none")
        return {k: np.asarray(getattr(r, k), float).tolist()
                for k in ("theta", "std", "sigma_deg", "rms_deg", "converged")}
""")


def _run(code, *argv):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               GAZESHARE_CACHE_DIR="off")
    out = subprocess.run([sys.executable, "-c", _FIT + textwrap.dedent(code), *argv], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _same(a, b):
    for k in a:
        np.testing.assert_array_equal(np.array(a[k]), np.array(b[k]), err_msg=k)


_TWO_AND_ONE = """
    import jax
    from gazeshare.fitting._api import enable_compile_cache
    assert len(jax.devices()) == 2, jax.devices()
    enable_compile_cache(sys.argv[-1])
    sharded = []
    orig = _compile._sharded
    def spy(name, *a, **k):
        sharded.append(name)
        return orig(name, *a, **k)
    _compile._sharded = spy
    two = fit()
    how = dict(_compile.export_counts)
    with _compile.devices(jax.devices()[:1]):
        one = fit()
    print(json.dumps({"two": two, "one": one, "sharded": sharded, "how": how}))
"""


def test_two_host_devices_give_the_one_device_fit_and_the_cache_keeps_it(tmp_path):
    """One subprocess traces (export cache miss) and fits on 2 devices, then on 1; a second
    one finds the exported solver on disk (no tracing) and must give the same fit."""
    cache = str(tmp_path / "cache")
    first = _run(_TWO_AND_ONE, cache)
    assert "solve_units" in first["sharded"]  # the solver itself ran sharded
    assert first["how"]["miss"] and not first["how"]["disk"] and not first["how"]["off"]
    _same(first["two"], first["one"])
    assert np.isfinite(np.array(first["one"]["theta"])).all()
    assert any(f.endswith(".jaxexport") for f in os.listdir(tmp_path / "cache" / "exported"))
    # the one-device programs are kept compiled too, and loaded as they are
    kept = [f for f in os.listdir(tmp_path / "cache" / "exported") if f.endswith(".jaxexec")]
    assert kept
    again = _run(_TWO_AND_ONE, cache)
    assert again["how"]["disk"] and not again["how"]["miss"] and not again["how"]["off"]
    _same(first["two"], again["two"])
    _same(first["one"], again["one"])
    # a damaged compiled program is compiled again from the exported one: the same fit.
    # JAX's compilation cache gives that program back, and an executable it gave back is
    # not kept (it would serialise without its kernels): the damaged file is removed.
    for f in kept:
        (tmp_path / "cache" / "exported" / f).write_bytes(b"not a program")
    third = _run(_TWO_AND_ONE, cache)
    assert not third["how"]["miss"] and not third["how"]["off"]
    _same(first["one"], third["one"])
    left = os.listdir(tmp_path / "cache" / "exported")
    assert not [f for f in kept if f in left]


_ONE_VERSION = """
    from gazeshare.fitting._api import enable_compile_cache
    enable_compile_cache(sys.argv[-1])
    _compile._SOURCE_HASH = sys.argv[-2]  # the gazeshare version whose program this is
    r = fit_share(table, info=info, by="subject", pooling="none", intervals="wald",
                  goodness=False)
    print(json.dumps({"how": dict(_compile.export_counts),
                      "theta": np.asarray(r.theta, float).tolist()}))
"""


def test_a_new_version_of_an_unchanged_program_is_compiled_once_and_kept(tmp_path):
    """Another gazeshare source (an edited comment) exports the same program under a new
    key. It must not come back from JAX's compilation cache, which holds the old key's
    compile: an executable given back by that cache cannot be kept, so every later run
    would load the program the slow way. It is compiled and kept as an executable."""
    cache = str(tmp_path / "cache")
    env = dict(os.environ, GAZESHARE_CACHE_DIR="off")
    env.pop("XLA_FLAGS", None)

    def run(version):
        out = subprocess.run([sys.executable, "-c", _FIT + textwrap.dedent(_ONE_VERSION),
                              version, cache], env=env, capture_output=True, text=True,
                             timeout=600)
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    def kept():
        return {f for f in os.listdir(tmp_path / "cache" / "exported") if f.endswith(".jaxexec")}

    first = run("version-one")
    assert first["how"]["miss"] and not first["how"]["off"]
    old = kept()
    assert old
    second = run("version-two")
    assert second["how"]["miss"]  # a new key: traced again
    assert kept() - old  # compiled, not given back by JAX's cache, so kept
    np.testing.assert_array_equal(np.array(first["theta"]), np.array(second["theta"]))
