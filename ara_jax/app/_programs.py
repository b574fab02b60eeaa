"""The command's traced programs kept between runs: ``jax.export`` beside the compilation cache.

JAX's persistent cache keeps what XLA compiled, but a new process still traces and lowers the
closed loop before it can look there: 2.1 s of a warm ``ara-jax simulate`` of case 7.2 on the
2-core machine, a third of it. :class:`ProgramCache` keeps the lowered program itself
(``jax.export``, serialised) under a key of everything that decides it: the resolved config
(all of it: a changed gain misses, which is safe, never wrong), the program's static arguments,
the shapes and dtypes of its inputs, the package's own source (every ``.py`` file of
``ara_jax``, so an edited or upgraded package never meets an old program), JAX's and jaxlib's
versions, the 64-bit mode, the backend and ``XLA_FLAGS``. A hit deserialises in milliseconds
and calls the program on the scenario's leaves; its compilation then comes from the persistent
cache as before. Anything that fails (no ``flatbuffers``, which JAX's serialisation needs; an
unreadable or foreign file) falls back to tracing, as without the cache. Only the command makes
one, for its own runs: ``ara_jax.run`` from Python traces as it always has.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from functools import lru_cache
from pathlib import Path

import jax

__all__ = ["ProgramCache", "source_digest"]

#: The layout of the cache's files; a new layout never reads an old one's.
VERSION = 1
#: The folder's cap, bytes: past it the programs used least recently go first (a program is
#: about 0.2 MB; each config a user runs keeps two).
MAX_BYTES = 256 * 1024**2


@lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 of every ``.py`` file of the package (name and bytes), in sorted order."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


class ProgramCache:
    """Lowered programs in ``folder`` (made when first written). :meth:`call` runs one."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.hits = 0
        self.misses = 0

    def key(self, name: str, config: dict, static, leaves) -> str:
        import jaxlib
        from jax import export  # noqa: F401  (the key names what a hit will need)

        avals = [(tuple(x.shape), str(x.dtype)) for x in leaves]
        payload = json.dumps(
            {
                "version": VERSION,
                "name": name,
                "config": config,
                "static": repr(static),
                "avals": avals,
                "source": source_digest(),
                "jax": jax.__version__,
                "jaxlib": jaxlib.__version__,
                "x64": bool(jax.config.jax_enable_x64),
                "backend": jax.default_backend(),
                "xla_flags": os.environ.get("XLA_FLAGS", ""),
            },
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(payload.encode()).hexdigest()

    def call(self, name: str, fn, config: dict, static: tuple, tree):
        """``fn(tree, *static)``, from the kept program when there is one (else traced, lowered
        and kept): ``fn`` the program as the caller runs it without the cache (jitted, its
        ``static`` arguments static), ``config`` a JSON-able description that decides
        ``tree``'s structure (the resolved config)."""
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        try:
            key = self.key(name, config, static, leaves)
        except Exception:  # noqa: BLE001 - no key (no jax.export): trace as without the cache
            return fn(tree, *static)
        try:
            program, out_tree = self._load(key)
        except Exception:  # noqa: BLE001 - a damaged or foreign file: made again below
            program, out_tree = None, None
        if program is None:
            self.misses += 1
            program, out_tree = self._export(key, fn, treedef, static, leaves)
        else:
            self.hits += 1
        if program is None:
            return fn(tree, *static)
        return jax.tree_util.tree_unflatten(out_tree, jax.jit(program.call)(*leaves))

    def prune(self, max_bytes: int = MAX_BYTES) -> None:
        """Remove the least recently used programs until the folder holds at most ``max_bytes``."""
        files = sorted(
            (f for f in self.folder.iterdir() if f.suffix in (".jaxexport", ".tree")),
            key=lambda f: f.stat().st_mtime,
        )
        total = sum(f.stat().st_size for f in files)
        for f in files:
            if total <= max_bytes:
                break
            total -= f.stat().st_size
            f.unlink(missing_ok=True)

    def _paths(self, key: str) -> tuple[Path, Path]:
        return self.folder / f"{key}.jaxexport", self.folder / f"{key}.tree"

    def _load(self, key: str):
        from jax import export

        prog, tree = self._paths(key)
        if not (prog.exists() and tree.exists()):
            return None, None
        found = export.deserialize(bytearray(prog.read_bytes())), pickle.loads(tree.read_bytes())
        for path in (prog, tree):  # used now: the last to go
            os.utime(path)
        return found

    def _export(self, key: str, fn, treedef, static, leaves):
        from jax import export

        from ..io.files import atomic_write_bytes

        box = {}

        def flat(*ls):
            out = fn(jax.tree_util.tree_unflatten(treedef, list(ls)), *static)
            flat_out, box["tree"] = jax.tree_util.tree_flatten(out)
            return flat_out

        try:
            exported = export.export(jax.jit(flat))(*leaves)
            blob = exported.serialize()
            tree = pickle.dumps(box["tree"])
        except Exception:  # noqa: BLE001 - cannot be kept (no flatbuffers...): trace instead
            return None, None
        prog, tpath = self._paths(key)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(tpath, tree)
            atomic_write_bytes(prog, bytes(blob))
            self.prune()
        except OSError:
            pass  # a read-only cache: this run still uses the program it made
        return exported, box["tree"]
