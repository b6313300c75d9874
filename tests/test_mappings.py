"""neckjax.core.mappings: counting a process's memory mappings and releasing compiled programs."""

import os

import jax
import jax.numpy as jnp
import pytest

from neckjax.core import mappings

linux = pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs /proc (Linux)")


@linux
def test_compiled_programs_hold_mappings_and_release_frees_them():
    """Compiling distinct programs adds mappings; release_compiled gives them back (a program
    that is called again still gives the same result)."""

    def make(k):
        return jax.jit(lambda x: jnp.sin(x) * (1.0 + k) + jnp.cumsum(x) ** 2)

    x = jnp.linspace(0.0, 1.0, 64)
    fns = [make(k) for k in range(12)]
    before = mappings.mapped_regions()
    first = [f(x).block_until_ready() for f in fns]
    grown = mappings.mapped_regions()
    assert grown > before
    mappings.release_compiled()
    assert mappings.mapped_regions() < grown
    again = fns[3](x)
    assert bool(jnp.array_equal(again, first[3]))


@linux
def test_release_if_crowded_acts_only_past_the_fraction(monkeypatch):
    calls = []
    monkeypatch.setattr(mappings, "release_compiled", lambda: calls.append(1))
    n = mappings.mapped_regions()
    monkeypatch.setattr(mappings, "map_limit", lambda: 10 * n)
    assert mappings.release_if_crowded(0.5) is False and not calls
    monkeypatch.setattr(mappings, "map_limit", lambda: n)
    assert mappings.release_if_crowded(0.5) is True and calls == [1]
    with pytest.raises(ValueError, match="fraction"):
        mappings.release_if_crowded(1.5)


def test_map_limit_is_the_kernel_setting():
    limit = mappings.map_limit()
    if os.path.exists("/proc/sys/vm/max_map_count"):
        assert limit == int(open("/proc/sys/vm/max_map_count").read())
    else:
        assert limit == mappings.DEFAULT_MAP_LIMIT
