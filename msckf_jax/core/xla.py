"""`jit`: `jax.jit` with the XLA compiler options the filter's programs are compiled with."""

import functools

import jax

# On a CPU, XLA's loop emitters instead of its MLIR fusion emitters. Measured on a 2-core CPU
# (jaxlib 0.10.2), in one process against the defaults: `on_frame` compiles in 7.0 s instead
# of 13.5 s and with 107 MB instead of 580 MB at its peak, the compiled scan of the real
# tracks in 12.9 s instead of 19.0 s and its NLL gradient in 73 s instead of 96 s, for about
# the same run time (the scan and the gradient 1-5 % faster, `on_frame` 0-5 % slower).
_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def compiler_options() -> tuple[tuple[str, object], ...]:
    """The options (name, value) `jit` passes to XLA: `_CPU_OPTIONS` on the CPU backend when
    this jaxlib knows them, else none (XLA's defaults)."""
    if jax.default_backend() != "cpu":
        return ()
    try:
        jax.jit(lambda x: x + 1.0, compiler_options=_CPU_OPTIONS)(0.0)
    except Exception:  # noqa: BLE001 (an XLA without these options: its defaults)
        return ()
    return tuple(_CPU_OPTIONS.items())


def top_level_jit(fun, **kwargs):
    """``jax.jit(fun, **kwargs)`` with `compiler_options`, for a program only ever called at the
    top level (the online filter's, once per frame: no look at its arguments)."""
    return jax.jit(fun, compiler_options=dict(compiler_options()) or None, **kwargs)


def jit(fun, **kwargs):
    """``jax.jit(fun, **kwargs)``, compiled with `compiler_options` where it is called at the
    top level (JAX takes compiler options there only: inside another program, under `vmap` or
    `grad`, it is the plain `jax.jit`, and the outer program's options apply)."""
    return _TopLevel(fun, kwargs) if compiler_options() else jax.jit(fun, **kwargs)


class _TopLevel:
    """`jit`'s function: ``top`` (with the options) called with concrete arguments, ``plain``
    with traced ones."""

    def __init__(self, fun, kwargs: dict):
        # its name and docstring, not its attributes (a `vmap` of a `_TopLevel` carries its)
        functools.update_wrapper(self, fun, updated=())
        self.top = top_level_jit(fun, **kwargs)
        self.plain = jax.jit(fun, **kwargs)

    def __call__(self, *args, **kwargs):
        traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((args, kwargs)))
        return (self.plain if traced else self.top)(*args, **kwargs)

    def _cache_size(self) -> int:
        """Programs compiled at the top level (one per input signature)."""
        return self.top._cache_size()
