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
