"""Stored programs: a jitted function's traced program kept on disk and used again without
tracing, by a new process or a new `StoredProgram`; the XLA options programs compile with."""

import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.core.xla import compiler_options, jit, top_level_jit
from msckf_jax.pipeline import compilation
from msckf_jax.pipeline.compilation import StoredProgram, stored
from tests.helpers import compiled_variants


class Pair(NamedTuple):
    a: jax.Array
    b: jax.Array


class Out(NamedTuple):
    total: jax.Array
    scaled: Pair


def _counting_function(traces: list):
    """A fresh jitted function (its own trace cache) that counts its Python executions."""
    def fn(pair: Pair, scale):
        traces.append(1)
        return Out(jnp.sum(pair.a) + jnp.sum(pair.b), Pair(pair.a * scale, pair.b - scale))
    return jax.jit(fn)


def test_a_stored_program_is_used_again_without_tracing(tmp_path):
    traces = []
    pair = Pair(jnp.arange(3.0), jnp.ones((2, 2)))
    expected = _counting_function([])(pair, 2.0)
    first = StoredProgram(_counting_function(traces), tmp_path, "settings")(pair, 2.0)
    assert len(traces) == 1
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".bin", ".json"]
    again = StoredProgram(_counting_function(traces), tmp_path, "settings")
    for result in (first, again(pair, 2.0)):
        assert isinstance(result, Out) and isinstance(result.scaled, Pair)
        for x, y in zip(jax.tree.leaves(result), jax.tree.leaves(expected)):
            np.testing.assert_array_equal(x, y)
    assert len(traces) == 1  # read from disk, not traced
    again(pair, 3.0)
    assert len(traces) == 1  # one program per signature, not per value


def test_calls_on_two_threads_at_once_trace_and_compile_once(tmp_path, monkeypatch):
    """The online filter warms a program up on a thread while its loop may call it."""
    traces, compiled = [], []

    def counting_jit(fun, **kwargs):
        compiled.append(1)
        return top_level_jit(fun, **kwargs)

    monkeypatch.setattr(compilation, "top_level_jit", counting_jit)

    def fn(pair: Pair, scale):
        traces.append(1)
        time.sleep(0.3)  # both threads inside the first call
        return Out(jnp.sum(pair.a), Pair(pair.a * scale, pair.b))

    program = StoredProgram(jax.jit(fn), tmp_path, "settings")
    pair = Pair(jnp.arange(3.0), jnp.ones((2, 2)))
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda s: program(pair, s), (2.0, 3.0)))
    assert len(traces) == 1 and len(compiled) == 1 and len(program.programs) == 1
    assert [float(r.scaled.a[2]) for r in results] == [4.0, 6.0]


def test_other_settings_or_shapes_are_traced_and_kept_apart(tmp_path):
    traces = []
    pair = Pair(jnp.arange(3.0), jnp.ones((2, 2)))
    StoredProgram(_counting_function(traces), tmp_path, "settings")(pair, 2.0)
    StoredProgram(_counting_function(traces), tmp_path, "other settings")(pair, 2.0)
    assert len(traces) == 2
    wider = Pair(jnp.arange(4.0), jnp.ones((2, 2)))
    out = StoredProgram(_counting_function(traces), tmp_path, "settings")(wider, 2.0)
    assert len(traces) == 3
    assert float(out.total) == 10.0
    assert len(list(tmp_path.glob("*.bin"))) == 3


def test_without_the_compilation_cache_the_function_is_not_stored():
    """Without the cache: the function itself (with `jit`'s options), one object per function,
    traced once."""
    assert jax.config.jax_compilation_cache_dir is None
    traces = []
    jitted = _counting_function(traces)
    program = stored(jitted, "settings")
    assert stored(jitted, "settings") is program and not isinstance(program, StoredProgram)
    pair = Pair(jnp.arange(3.0), jnp.ones((2, 2)))
    assert float(program(pair, 2.0).total) == 7.0 and float(program(pair, 3.0).total) == 7.0
    assert len(traces) == 1


def test_an_unreadable_stored_program_is_traced_again(tmp_path):
    traces = []
    pair = Pair(jnp.arange(3.0), jnp.ones((2, 2)))
    StoredProgram(_counting_function(traces), tmp_path, "settings")(pair, 2.0)
    (stored_file,) = tmp_path.glob("*.bin")
    stored_file.write_bytes(b"half a file")
    out = StoredProgram(_counting_function(traces), tmp_path, "settings")(pair, 2.0)
    assert len(traces) == 2 and float(out.total) == 7.0
    assert not list(tmp_path.glob("*.part"))
    StoredProgram(_counting_function(traces), tmp_path, "settings")(pair, 2.0)
    assert len(traces) == 2  # the rewritten file is whole


def test_the_same_function_and_settings_get_the_program_already_loaded(tmp_path):
    """A second run in one process (a new filter, so a new jitted function of the same name
    and settings) gets the `StoredProgram` the first made, with the programs it loaded; other
    settings, or another directory, get their own. (Nothing is called here: a compilation
    would fix this process's persistent cache on ``tmp_path``.)"""
    previous = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", str(tmp_path / "a"))
        first = stored(_counting_function([]), "settings")
        assert isinstance(first, StoredProgram) and first.directory == tmp_path / "a" / "exported"
        assert stored(_counting_function([]), "settings") is first
        assert stored(_counting_function([]), "other settings") is not first
        jax.config.update("jax_compilation_cache_dir", str(tmp_path / "b"))
        assert stored(_counting_function([]), "settings") is not first
    finally:
        jax.config.update("jax_compilation_cache_dir", previous)


def test_programs_compile_with_the_options_xla_measured_faster_with():
    """On the CPU, `jit` compiles with XLA's loop emitters (this jaxlib knows the option: a
    jaxlib without it would fall back to XLA's defaults, and `msckf_jax.core.xla`'s figures
    would no longer hold); the program computes what `jax.jit`'s does, also called inside
    another program and under `vmap` (where JAX refuses compiler options)."""
    if jax.default_backend() == "cpu":
        assert dict(compiler_options()) == {"xla_cpu_use_fusion_emitters": False}
    x = jnp.linspace(-2.0, 2.0, 7)
    fn = lambda v: jnp.sum(jnp.sin(v) * jnp.exp(v))
    program = jit(fn)
    expected = float(jax.jit(fn)(x))
    assert abs(float(program(x)) - expected) < 1e-14
    assert abs(float(jax.jit(lambda v: 2.0 * program(v))(x)) - 2.0 * expected) < 1e-13
    batch = jax.vmap(program)(jnp.stack([x, -x]))
    assert abs(float(batch[0]) - expected) < 1e-14 and batch.shape == (2,)
    assert compiled_variants(program) == 1  # the top-level call's
    # a `jit` of a `vmap` of a `jit`: batched (the outer took the inner's programs once)
    batched = jit(jax.vmap(program))(jnp.stack([x, -x]))
    assert np.abs(np.asarray(batched) - np.asarray(batch)).max() < 1e-14
