"""Compiled executables on disk (neckjax.core.executables): written once, loaded by key, rebuilt
when the key changes or the file is damaged or untrusted, and the loaded program gives the same
bits as a fresh compile."""

from __future__ import annotations

import contextlib
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from neckjax.core import executables as E


def _program(x, y, *, scale, mode):
    """A small program with a loop and a static option (module level: keyable)."""
    def body(c):
        i, v = c
        return i + 1, jnp.sin(v) * scale + jnp.cos(v * y)

    v = jax.lax.while_loop(lambda c: c[0] < 20, body, (0, x))[1]
    return {"v": v if mode == "plain" else jnp.cumsum(v), "mode": mode}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setattr(E, "folder", lambda: tmp_path)
    E.clear_memory()
    E.COUNTS.clear()
    yield tmp_path
    E.clear_memory()


def _counts():
    return dict(E.COUNTS.get("_program", {"compiled": 0, "loaded": 0}))


X, Y = np.linspace(0.1, 1.0, 7), np.asarray(0.3)


def test_written_then_loaded_with_the_same_bits_as_a_fresh_compile(cache):
    out = E.call(_program, X, Y, scale=1.5, mode="plain")
    files = list(cache.glob("_program-*.bin"))
    assert len(files) == 1 and _counts() == {"compiled": 1, "loaded": 0}
    assert files[0].stat().st_mode & 0o077 == 0  # private to the user
    E.clear_memory()
    again = E.call(_program, X, Y, scale=1.5, mode="plain")
    assert _counts() == {"compiled": 1, "loaded": 1}
    fresh = eqx.filter_jit(_program)(X, Y, scale=1.5, mode="plain")
    assert again["mode"] == out["mode"] == "plain"  # the static part of the output comes back
    assert np.asarray(again["v"]).tobytes() == np.asarray(fresh["v"]).tobytes()
    assert np.asarray(out["v"]).tobytes() == np.asarray(fresh["v"]).tobytes()
    E.call(_program, X, Y, scale=1.5, mode="plain")  # in memory now: no disk, no compile
    assert _counts() == {"compiled": 1, "loaded": 1}


def test_each_static_value_and_shape_is_its_own_executable(cache):
    a = E.call(_program, X, Y, scale=1.5, mode="plain")
    b = E.call(_program, X, Y, scale=2.0, mode="plain")
    c = E.call(_program, X[:3], Y, scale=1.5, mode="cumsum")
    assert len(list(cache.glob("*.bin"))) == 3 and _counts()["compiled"] == 3
    assert not np.allclose(a["v"], b["v"]) and c["v"].shape == (3,)


def test_stale_key_is_rebuilt(cache, monkeypatch):
    E.call(_program, X, Y, scale=1.5, mode="plain")
    (old,) = cache.glob("*.bin")
    E.clear_memory()
    real = E.environment()
    monkeypatch.setattr(E, "environment", lambda: real.replace("jaxlib=", "jaxlib=0.0.0+other-"))
    out = E.call(_program, X, Y, scale=1.5, mode="plain")
    assert _counts() == {"compiled": 2, "loaded": 0}  # another jaxlib: never the old file
    assert len(list(cache.glob("*.bin"))) == 2 and old.exists()
    np.testing.assert_array_equal(out["v"], _program(X, Y, scale=1.5, mode="plain")["v"])


def test_a_file_holding_another_key_is_not_used(cache):
    E.call(_program, X, Y, scale=1.5, mode="plain")
    (path,) = cache.glob("*.bin")
    E.call(_program, X, Y, scale=2.0, mode="plain")
    (path2,) = set(cache.glob("*.bin")) - {path}
    os.replace(path2, path)  # the scale=2 executable under the scale=1.5 name
    E.clear_memory()
    out = E.call(_program, X, Y, scale=1.5, mode="plain")
    assert _counts()["loaded"] == 0 and _counts()["compiled"] == 3
    np.testing.assert_array_equal(out["v"], _program(X, Y, scale=1.5, mode="plain")["v"])


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_corrupt_file_is_rebuilt_with_a_note(cache, capsys, damage):
    E.call(_program, X, Y, scale=1.5, mode="plain")
    (path,) = cache.glob("*.bin")
    data = path.read_bytes()
    path.write_bytes(b"not an executable" if damage == "garbage" else data[: len(data) // 2])
    E.clear_memory()
    out = E.call(_program, X, Y, scale=1.5, mode="plain")
    err = capsys.readouterr().err
    assert str(path) in err and "compiling again" in err
    assert _counts() == {"compiled": 2, "loaded": 0}
    np.testing.assert_array_equal(out["v"], _program(X, Y, scale=1.5, mode="plain")["v"])
    E.clear_memory()
    E.call(_program, X, Y, scale=1.5, mode="plain")  # the rewritten file loads
    assert _counts() == {"compiled": 2, "loaded": 1}


def test_a_file_writable_by_others_is_not_loaded(cache, capsys):
    E.call(_program, X, Y, scale=1.5, mode="plain")
    (path,) = cache.glob("*.bin")
    path.chmod(0o666)
    E.clear_memory()
    E.call(_program, X, Y, scale=1.5, mode="plain")
    assert "writable by others" in capsys.readouterr().err
    assert _counts() == {"compiled": 2, "loaded": 0}


def test_closures_lambdas_and_traced_calls_stay_off_disk(cache):
    scale = 1.5

    def local(x, y):
        return _program(x, y, scale=scale, mode="plain")

    v = E.call(local, X, Y)["v"]
    np.testing.assert_array_equal(v, _program(X, Y, scale=1.5, mode="plain")["v"])
    g = jax.jit(lambda x: E.call(_program, x, Y, scale=1.5, mode="plain")["v"])(X)
    np.testing.assert_allclose(g, v, rtol=1e-14)
    vm = jax.vmap(lambda x: E.call(_program, x, Y, scale=1.5, mode="plain")["v"])(np.stack([X, X]))
    np.testing.assert_allclose(vm[1], v, rtol=1e-14)
    assert list(cache.glob("*.bin")) == []


def test_no_folder_means_memory_only(monkeypatch, tmp_path):
    monkeypatch.setattr(E, "folder", lambda: None)
    E.clear_memory()
    E.COUNTS.clear()
    a = E.call(_program, X, Y, scale=1.5, mode="plain")
    b = E.call(_program, X, Y, scale=1.5, mode="plain")
    assert _counts() == {"compiled": 1, "loaded": 0}
    assert np.asarray(a["v"]).tobytes() == np.asarray(b["v"]).tobytes()
    E.clear_memory()


def test_compiler_options_are_part_of_the_key(cache):
    E.call(_program, X, Y, scale=1.5, mode="plain")
    E.call(_program, X, Y, scale=1.5, mode="plain",
           compiler_options={"xla_cpu_enable_fast_math": False})  # fmt: skip
    assert len(list(cache.glob("*.bin"))) == 2 and _counts()["compiled"] == 2


def _with_callback(x):
    """A program with a host callback: it runs, but its executable cannot be serialized."""
    y = jax.pure_callback(lambda v: np.asarray(v) * 2.0, jax.ShapeDtypeStruct(x.shape, x.dtype), x)
    return jnp.sin(y)


def test_a_program_that_cannot_be_serialized_runs_from_memory(cache):
    a = E.call(_with_callback, X)
    b = E.call(_with_callback, X)
    np.testing.assert_allclose(a, np.sin(2.0 * X), rtol=1e-15)
    np.testing.assert_array_equal(a, b)
    assert list(cache.glob("*.bin")) == []  # nothing written, nothing half-written
    assert E.COUNTS["_with_callback"] == {"compiled": 1, "loaded": 0}


@eqx.filter_jit
def _checked(x):
    """A jitted function with an equinox runtime check, as diffrax's and lineax's solves are."""
    return jnp.sqrt(eqx.error_if(x, x < 0, "negative"))


def _calls_checked(x):
    return _checked(x) * 2.0


def test_a_nan_mode_program_is_not_handed_an_earlier_raising_trace(cache):
    """JAX's trace cache is not keyed on equinox's error mode: once ``_checked`` ran with raising
    checks (a host callback), a program traced under ``lenient_errors`` would reuse that jaxpr,
    callback included, and could neither be written nor behave as its key says (NaN, no raise)."""
    from neckjax.core.errors import lenient_errors

    _checked(jnp.asarray(X))  # traced with the default (raising) checks
    with pytest.raises(Exception, match="negative"):
        _checked(-jnp.asarray(X))
    with lenient_errors():
        out = E.call(_calls_checked, -X)
    assert len(list(cache.glob("_calls_checked-*.bin"))) == 1
    assert np.all(np.isnan(np.asarray(out)))  # the NaN-mode check, not the raising one
    # kept apart by lenient_errors' own trace context, not by clearing the process's caches
    assert E.COUNTS["_calls_checked"].get("retraced", 0) == 0
    with pytest.raises(Exception, match="negative"):  # and the raising trace is still raising
        _checked(-jnp.asarray(X))
    E.clear_memory()
    with lenient_errors():
        again = E.call(_calls_checked, X)
    assert E.COUNTS["_calls_checked"] == {"compiled": 1, "loaded": 1}
    np.testing.assert_allclose(again, 2.0 * np.sqrt(X), rtol=1e-15)


def test_a_nan_mode_program_holding_callbacks_is_traced_afresh(cache, monkeypatch):
    """The backstop, where lenient_errors' separate trace context is missing: a NaN-mode program
    that still holds a host callback is traced again after the caches are cleared."""
    from neckjax.core import errors
    from neckjax.core.errors import lenient_errors

    monkeypatch.setattr(errors, "_own_trace_context", contextlib.nullcontext)
    _checked(jnp.asarray(X) + 1.0)  # raising checks, in the default trace context
    with lenient_errors():
        out = E.call(_calls_checked, -X - 1.0)
    assert E.COUNTS["_calls_checked"]["retraced"] == 1
    assert len(list(cache.glob("_calls_checked-*.bin"))) == 1
    assert np.all(np.isnan(np.asarray(out)))


@eqx.filter_jit
def _checked_too(x):
    return jnp.log(eqx.error_if(x, x <= 0, "not positive"))


def _calls_checked_too(x):
    return _checked_too(x) + 1.0


def test_a_raising_trace_is_not_handed_an_earlier_nan_mode_one(cache):
    """The other direction: ``_checked_too`` traced first inside a NaN-mode program, a program
    traced afterwards with the default checks (as a user's ``jax.jit`` around ``simulate``) still
    raises."""
    from neckjax.core.errors import lenient_errors

    with lenient_errors():
        assert np.all(np.isnan(np.asarray(E.call(_calls_checked_too, -X))))
    with pytest.raises(Exception, match="not positive"):
        jax.jit(_calls_checked_too)(-jnp.asarray(X))
