"""The kernel's numba cache (cable_core/numba_cache.py): its key follows the content of the code the kernel
compiles, not where that code lies, and an unwritable cache folder means compiling without a cache."""
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import cable_core
from cable_core import kernels

PACKAGE = Path(cable_core.__file__).parent
ROOT = PACKAGE.parent


def _copy_digest(folder: Path) -> str:
    """The cache key of the package copied to ``folder/cable_core`` (its numba_cache module loaded from there
    under the package's own name, so only the files differ)."""
    spec = importlib.util.spec_from_file_location("cable_core.numba_cache", folder / "cable_core" / "numba_cache.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.source_digest("0.0")


def test_the_key_follows_the_compiled_code_not_its_place(tmp_path):
    """Two copies of the package in different folders share a key; a comment added to axial.py or seabed.py
    (whose functions and constants the kernel compiles in: numba's own cache missed these, the stale-kernel
    trap) changes it; a change to cli.py (never compiled) does not."""
    copies = []
    for name in "ab":
        shutil.copytree(PACKAGE, tmp_path / name / "cable_core", ignore=shutil.ignore_patterns("__pycache__"))
        copies.append(tmp_path / name)
    key = _copy_digest(copies[0])
    assert _copy_digest(copies[1]) == key
    with open(copies[1] / "cable_core" / "cli.py", "a") as fh:
        fh.write("# a comment\n")
    assert _copy_digest(copies[1]) == key
    seen = {key}
    for helper in ("axial.py", "seabed.py", "kernels.py"):
        with open(copies[1] / "cable_core" / helper, "a") as fh:
            fh.write("# a comment\n")
        seen.add(_copy_digest(copies[1]))
    assert len(seen) == 4


@pytest.mark.skipif(kernels.numba is None, reason="numba not installed")
def test_an_unwritable_cache_folder_compiles_without_a_cache(tmp_path):
    """CABLE_CORE_CACHE_DIR below a regular file cannot be created: the package imports, says so, its
    kernel functions have numba's null cache, one of them compiles and runs, and nothing is written."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    code = ("from numba.core.caching import NullCache\n"
            "from cable_core import kernels, numba_cache\n"
            "assert numba_cache.CACHE_DIR is None\n"
            "assert isinstance(kernels._cable_forces._cache, NullCache)\n"
            "print(kernels._wet_fraction(-0.5, 2.0)[0])\n"
            "print(numba_cache.STATUS)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={**os.environ, "CABLE_CORE_CACHE_DIR": str(blocker / "cache")})
    assert run.returncode == 0, run.stderr
    value, status = run.stdout.splitlines()
    assert float(value) == 0.75                                  # 0.5 - z / d: a quarter above water
    assert status.startswith("no numba cache") and str(blocker) in status
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_old_and_surplus_cache_folders_are_pruned(tmp_path):
    """Of KEEP_FOLDERS + 4 folders (the oldest 40 days old), the one in use and the KEEP_FOLDERS - 1 most
    recently used others stay; the old one and the least recently used go."""
    import time
    from cable_core import numba_cache
    now = time.time()
    count = numba_cache.KEEP_FOLDERS + 4
    folders = []
    for k in range(count):
        folder = tmp_path / f"cable_core-{k:03d}"
        folder.mkdir()
        (folder / "x.nbi").write_text("")
        age = 40 * 86400.0 if k == count - 1 else 60.0 * k          # folder 0 the newest
        os.utime(folder, (now - age, now - age))
        folders.append(folder)
    in_use = folders[10]
    numba_cache._prune(tmp_path, in_use)
    others = [f for f in folders if f != in_use]
    assert sorted(tmp_path.iterdir()) == sorted([in_use, *others[:numba_cache.KEEP_FOLDERS - 1]])
