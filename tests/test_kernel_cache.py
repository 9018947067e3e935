"""The compiled kernels' cache (coop_model.kernel_cache): one directory per version of
the sources, so that a change to a file whose functions a kernel calls is never run
from a stale cache (numba alone checks only the kernel's own file)."""
from __future__ import annotations

import subprocess
import sys

from coop_model import kernel_cache


def test_the_digest_changes_with_any_file_of_any_kernel_package(tmp_path):
    a, b = tmp_path / "coop_model", tmp_path / "coop_sim"
    for d in (a, b):
        d.mkdir()
        (d / "kernels.py").write_text("x = 1\n")
    before = kernel_cache.source_digest([a, b])
    assert kernel_cache.source_digest([a, b]) == before
    (b / "kernels.py").write_text("x = 2\n")
    assert kernel_cache.source_digest([a, b]) != before
    (b / "kernels.py").write_text("x = 1\n")
    (b / "new.py").write_text("")
    assert kernel_cache.source_digest([a, b]) != before


def test_numba_caches_this_version_of_the_sources_under_its_own_directory(tmp_path):
    code = ("import numba.core.config as c, coop_sim.closed_chain, coop_model.kernel_cache as k; "
            "print(c.CACHE_DIR); print(k.kernel_cache_dir())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"NUMBA_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin",
                              "HOME": str(tmp_path)}).stdout.split()
    assert out[0] == out[1] and out[0].startswith(str(tmp_path))
    assert len(out[0].rsplit("/", 1)[1]) == 16


KERNEL = "import numba\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2.0 * x\n"


def _run_copy(source_dir, cache_dir):
    """Import the kernel of ``source_dir`` in a fresh interpreter; its cache hits, misses
    and directory."""
    code = ("import sys, coop_model; sys.path.insert(0, sys.argv[1]); import kern; "
            "kern.twice(1.0); s = kern.twice.stats; "
            "print(sum(s.cache_hits.values()), sum(s.cache_misses.values()), s.cache_path)")
    out = subprocess.run([sys.executable, "-c", code, str(source_dir)], capture_output=True,
                         text=True, check=True,
                         env={"NUMBA_CACHE_DIR": str(cache_dir), "PATH": "/usr/bin:/bin",
                              "HOME": str(cache_dir)}).stdout.split()
    return int(out[0]), int(out[1]), out[2]


def test_the_same_kernel_installed_at_two_paths_compiles_once(tmp_path):
    """A colcon install beside the venv's editable one loads the venv's compiled copy."""
    cache = tmp_path / "cache"
    copies = [tmp_path / where / "coop_sim" for where in ("venv", "colcon_install")]
    for directory in copies:
        directory.mkdir(parents=True)
        (directory / "kern.py").write_text(KERNEL)
    assert _run_copy(copies[0], cache)[:2] == (0, 1)
    hits, misses, path = _run_copy(copies[1], cache)
    assert (hits, misses) == (1, 0) and path.endswith("/coop_sim")


def test_an_edited_copy_at_the_same_package_name_recompiles(tmp_path):
    cache = tmp_path / "cache"
    first, second = (tmp_path / where / "coop_sim" for where in ("a", "b"))
    for directory, body in ((first, KERNEL), (second, KERNEL.replace("2.0", "3.0"))):
        directory.mkdir(parents=True)
        (directory / "kern.py").write_text(body)
    _run_copy(first, cache)
    assert _run_copy(second, cache)[:2] == (0, 1)
    assert _run_copy(first, cache)[:2] == (0, 1)     # and the first is not served the second's


def test_kernels_of_other_packages_keep_numbas_own_place(tmp_path):
    directory = tmp_path / "somebody_else"
    directory.mkdir()
    (directory / "kern.py").write_text(KERNEL)
    path = _run_copy(directory, tmp_path / "cache")[2]
    assert not path.endswith("/somebody_else") and "somebody_else_" in path
