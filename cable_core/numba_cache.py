"""Where numba caches the compiled kernel: a per-user folder named after the content of the code it compiles.

numba's own cache sits next to each source file (or under a hash of its folder's path) and is keyed on
that one file, so a package copied afresh (the core bundled in each extraction of the FMU) never hits it,
and editing a helper that the kernel compiles in (axial.py, seabed.py) left a stale kernel in place. Here the cache of every compiled
function of this package lives in

    <root>/<package name>-<digest>/      root: $CABLE_CORE_CACHE_DIR, else $XDG_CACHE_HOME/cable-sim/numba,
                                         else ~/.cache/cable-sim/numba

where the digest covers the package's name, numba's version and the bytes of every module whose code or
constants the kernel compiles (``kernel_sources``: kernels.py and the modules of this package it imports
at module level, transitively). A copy of the same code elsewhere finds the same folder; a change to any
of those files gives a new one. The package's name is part of the key because numba's cached code refers
to its module by name (the FMU's copy is ``cabletow_core_<build tag>``). Folders unused for
``PRUNE_AFTER_DAYS``, and all but the ``KEEP_FOLDERS`` most recently used, are removed. If the folder
cannot be created or written, nothing is cached (the kernels compile in every process, ~18 s) and
``STATUS`` says why.
"""
from __future__ import annotations

import ast
import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
PACKAGE = __name__.rpartition(".")[0]
ROOT_VARIABLE = "CABLE_CORE_CACHE_DIR"
PRUNE_AFTER_DAYS = 30
KEEP_FOLDERS = 64                 # <= ~1 MB each; every FMU build adds one

CACHE_DIR: Path | None = None     # the folder in use once install() succeeded
DIGEST = ""                       # its key, also numba's source stamp
STATUS = "not installed"          # one line for logs: the folder, or why nothing is cached


def kernel_sources(entry: str = "kernels.py") -> list[Path]:
    """The package's source files the compiled kernel depends on: ``entry`` and every module of this
    package it imports at module level (``from .x import ...``, also inside a top-level try/if),
    transitively; sorted. numba compiles only module-level names, so nothing else can enter the kernel."""
    seen, todo = set(), [PACKAGE_DIR / entry]
    while todo:
        path = todo.pop()
        if path in seen or not path.is_file():
            continue
        seen.add(path)
        statements = list(ast.parse(path.read_bytes()).body)
        while statements:
            node = statements.pop()
            if isinstance(node, (ast.Try, ast.If)):
                statements += [*node.body, *node.orelse, *getattr(node, "handlers", []), *getattr(node, "finalbody", [])]
            elif isinstance(node, ast.ExceptHandler):
                statements += node.body
            elif isinstance(node, ast.ImportFrom) and node.level == 1:
                names = [node.module] if node.module else [alias.name for alias in node.names]
                todo += [PACKAGE_DIR / f"{name.split('.')[0]}.py" for name in names]
    return sorted(seen)


def source_digest(numba_version: str) -> str:
    """sha256 (hex) of the package name, numba's version and the names and bytes of kernel_sources()."""
    h = hashlib.sha256(f"{PACKAGE}\0{numba_version}\0".encode())
    for path in kernel_sources():
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def cache_root() -> Path:
    """The folder holding the cache folders (see the module docstring)."""
    if os.environ.get(ROOT_VARIABLE):
        return Path(os.environ[ROOT_VARIABLE])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "cable-sim" / "numba"


def _prune(root: Path, keep: Path) -> None:
    """Remove the cache folders under ``root``, other than ``keep``, unused for PRUNE_AFTER_DAYS or beyond
    the KEEP_FOLDERS most recently used (each FMU build has its own: the folders would pile up)."""
    limit = time.time() - PRUNE_AFTER_DAYS * 86400.0
    try:
        folders = sorted((f for f in root.iterdir() if f.is_dir() and f != keep),
                         key=lambda f: f.stat().st_mtime, reverse=True)
        for rank, folder in enumerate(folders, start=1):
            if rank >= KEEP_FOLDERS or folder.stat().st_mtime < limit:
                shutil.rmtree(folder, ignore_errors=True)
    except OSError:                   # another process pruning at the same time
        pass


def install() -> Path | None:
    """Put this package's cache locator first in numba's list (once per process) and return the
    cache folder, or None (STATUS says why) when it cannot be written: then compile without a cache."""
    global CACHE_DIR, DIGEST, STATUS
    if CACHE_DIR is not None or STATUS != "not installed":
        return CACHE_DIR
    import numba
    from numba.core import caching
    DIGEST = source_digest(numba.__version__)
    try:
        folder = cache_root() / f"{PACKAGE}-{DIGEST[:16]}"
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
        os.utime(folder)                         # marks it used, for _prune
        _prune(folder.parent, folder)
    except (OSError, RuntimeError, KeyError) as exc:   # Path.home() raises the last two without a home
        STATUS = f"no numba cache (the kernel compiles in every process): {exc}"
        return None
    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl

    class ContentLocator(caching._CacheLocator):
        """numba cache locator for the functions of this package's files: CACHE_DIR, stamped DIGEST."""

        def __init__(self, py_func, py_file):
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return str(CACHE_DIR)

        def get_source_stamp(self):
            return DIGEST

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            if Path(py_file).resolve().parent != PACKAGE_DIR:
                return None
            return cls(py_func, py_file)

    impl._locator_classes.insert(0, ContentLocator)
    CACHE_DIR = folder
    STATUS = f"numba cache {folder}"
    return folder
