"""JAX's persistent compilation cache: where compiled programs are kept between processes (a
second run, or every sweep worker, compiles nothing already compiled); and the online filter's
traced programs kept beside them (`stored`), so a second run does not trace them either."""

import collections
import ctypes
import functools
import hashlib
import importlib
import json
import os
import threading
from pathlib import Path

import jax
import jaxlib
import numpy as np

from msckf_jax.core.xla import top_level_jit


def cache_dir() -> Path:
    """Where compiled programs are kept: ``$MSCKF_JAX_CACHE_DIR``, else ``msckf_jax/jax`` in
    the user's cache directory (``$XDG_CACHE_HOME``, else ``~/.cache``)."""
    if os.environ.get("MSCKF_JAX_CACHE_DIR"):
        return Path(os.environ["MSCKF_JAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "msckf_jax" / "jax"


def enable_compilation_cache(directory) -> None:
    """JAX's persistent compilation cache in ``directory``, for every compiled program."""
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@functools.cache
def _source_digest() -> str:
    """Digest of jax's version and the package's source: a stored program is used only by the
    code that traced it."""
    digest = hashlib.sha256(f"{jax.__version__} {jaxlib.__version__}".encode())
    for path in sorted(Path(__file__).parents[1].rglob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _named_tuples(treedef) -> set[type]:
    """The NamedTuple classes of a pytree structure; TypeError for another custom node."""
    node = treedef.node_data()
    found = set()
    if node is not None and node[0] not in (tuple, list, dict, type(None)):
        if not (issubclass(node[0], tuple) and hasattr(node[0], "_fields")):
            raise TypeError(f"{node[0]} is not a NamedTuple")
        found.add(node[0])
    for child in jax.tree_util.treedef_children(treedef):
        found |= _named_tuples(child)
    return found


_SERIALIZABLE: set[type] = set()


def _serializable(classes) -> None:
    """Let `jax.export` serialize pytrees of these NamedTuple classes (once per process)."""
    for cls in set(classes) - _SERIALIZABLE:
        jax.export.register_namedtuple_serialization(
            cls, serialized_name=f"{cls.__module__}.{cls.__qualname__}")
        _SERIALIZABLE.add(cls)


def _signature(args):
    leaves, treedef = jax.tree.flatten(args)
    return treedef, tuple((np.shape(x), x.dtype if hasattr(x, "dtype") else np.result_type(x))
                          for x in leaves)


class StoredProgram:
    """A `jax.jit` function whose traced programs (`jax.export`, one per input signature) are
    kept in ``directory``: a later process calls them without tracing or lowering the Python
    function again (seconds per program), and the persistent compilation cache then finds the
    compiled code. ``key`` names what the function closes over (its static settings). Calls
    from several threads at once trace and compile a signature once (the others wait).
    ``donate``: the positions of the arguments whose buffers the program may reuse (they
    are invalid after the call)."""

    def __init__(self, jitted, directory, key: str, donate: tuple[int, ...] = ()):
        self.jitted, self.directory, self.key = jitted, Path(directory), key
        self.donate = donate
        self.programs = {}
        self.lock = threading.Lock()

    def _load_or_export(self, args, signature):
        name = getattr(self.jitted, "__name__", "program")
        digest = hashlib.sha256(f"{self.key} {jax.default_backend()} {_source_digest()} "
                                f"{signature}".encode())
        path = self.directory / f"{name}-{digest.hexdigest()[:32]}"
        classes = _named_tuples(jax.tree.structure(args))
        try:
            names = json.loads(path.with_suffix(".json").read_text())
            _serializable(classes | {_class(n) for n in names})
            return jax.export.deserialize(bytearray(path.with_suffix(".bin").read_bytes()))
        except Exception:  # noqa: BLE001 (not stored yet, or unreadable: traced again)
            pass
        _serializable(classes)
        exported = jax.export.export(self.jitted)(*args)
        outputs = _named_tuples(exported.out_tree)
        _serializable(outputs)
        self.directory.mkdir(parents=True, exist_ok=True)
        # each file whole or absent (processes may share the directory); the list last
        _write_whole(path.with_suffix(".bin"), exported.serialize())
        _write_whole(path.with_suffix(".json"), json.dumps(
            sorted(f"{c.__module__}:{c.__qualname__}" for c in classes | outputs)).encode())
        return exported

    def __call__(self, *args):
        signature = _signature(args)
        program = self.programs.get(signature)
        if program is not None:
            return program(*args)
        with self.lock:  # a call on another thread (a warm-up) may be compiling it
            program = self.programs.get(signature)
            if program is not None:
                return program(*args)
            program = top_level_jit(self._load_or_export(args, signature).call,
                                    donate_argnums=self.donate)
            out = program(*args)  # compiled, or loaded from the cache, on this first call
            self.programs[signature] = program
        release_free_memory()
        return out


def release_free_memory() -> None:
    """Give the C heap's free pages back to the system (glibc's ``malloc_trim``; nothing
    elsewhere). Loading a program frees most of what it allocates, but glibc keeps it: a
    second 60 s run peaked about 30 MiB lower with this called once the programs had loaded."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (AttributeError, OSError, TypeError):  # not glibc (TypeError: no CDLL(None))
        pass


def _write_whole(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` by renaming a finished temporary file over it."""
    partial = path.with_name(f"{path.name}.{os.getpid()}.part")
    partial.write_bytes(data)
    os.replace(partial, path)


def _class(name: str) -> type:
    module, qualname = name.split(":")
    return getattr(importlib.import_module(module), qualname)


@functools.lru_cache(maxsize=32)
def _with_options(jitted, donate: tuple[int, ...]):
    return top_level_jit(jitted, donate_argnums=donate)


_LOADED: collections.OrderedDict = collections.OrderedDict()  # (name, key, directory) -> program
_LOADED_MAX = 16  # a few configurations' programs (an on_frame program holds ~100 MB)


def stored(jitted, key: str, donate: tuple[int, ...] = ()):
    """``jitted`` as a `StoredProgram` in the compilation cache's directory when the cache is
    on (`enable_compilation_cache`), else ``jitted`` compiled with `msckf_jax.core.xla`'s
    options (either way the program the online filter runs), the arguments at ``donate``
    donated. The same object for the same function name, ``key``, ``donate`` and directory
    while it is among the last `_LOADED_MAX` asked for, so that runs after the first in one
    process (a benchmark, a sweep) load nothing again
    (loading a run's programs, six then, took 1 s of the 1.8 s of a second replay of the
    real tracks)."""
    directory = jax.config.jax_compilation_cache_dir
    if directory is None:
        return _with_options(jitted, donate)
    index = (getattr(jitted, "__name__", "program"), key, donate, str(directory))
    if index not in _LOADED:
        _LOADED[index] = StoredProgram(jitted, Path(directory) / "exported", key, donate)
        while len(_LOADED) > _LOADED_MAX:
            _LOADED.popitem(last=False)
    _LOADED.move_to_end(index)
    return _LOADED[index]
