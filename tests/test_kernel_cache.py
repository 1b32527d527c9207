"""The compiled kernels' cache: stamped with every kernel file, so that no cached caller outlives a callee."""
import importlib
import re
import shutil
from pathlib import Path

import numba

from dbn import _numba

ROOT = Path(_numba.__file__).resolve().parent.parent


def _kernel_modules() -> list[str]:
    """Every project file that compiles with dbn._numba.jit, found by reading them."""
    found = []
    for folder in ("dbn", "sensors", "streams", "bench"):
        for path in sorted((ROOT / folder).glob("*.py")):
            if re.search(r"^from (dbn)?\._numba import jit", path.read_text(), re.M):
                found.append(path.relative_to(ROOT).as_posix())
    return found


def test_every_kernel_file_is_in_the_stamp():
    assert set(_kernel_modules()) | {"dbn/_numba.py"} == set(_numba.KERNEL_FILES)


def test_every_kernel_is_cached_with_the_stamp_of_all_kernel_files():
    """A kernel of each file is cached by roadbn's locator, whose source stamp is the digest of all the
    kernel files (numba's own would be its file's contents only)."""
    checked = 0
    for name in _numba.KERNEL_FILES:
        module = importlib.import_module(name[:-3].replace("/", "."))
        for obj in vars(module).values():
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.py_func.__module__ == module.__name__:
                locator = obj._cache._impl.locator
                assert isinstance(locator, _numba._AllKernels), (name, obj)
                assert locator.get_source_stamp() == _numba.kernels_digest()
                checked += 1
    assert checked > 40


def test_the_stamp_changes_with_any_kernel_file(tmp_path, monkeypatch):
    for name in _numba.KERNEL_FILES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / name, tmp_path / name)
    monkeypatch.setattr(_numba, "_ROOT", tmp_path)
    _numba.kernels_digest.cache_clear()
    try:
        before = _numba.kernels_digest()
        assert before == _numba.kernels_digest.__wrapped__()
        stamps = {before}
        for name in ("dbn/_filter_kernels.py", "sensors/vehicle.py"):
            with open(tmp_path / name, "a") as f:
                f.write("\n# edited\n")
            stamps.add(_numba.kernels_digest.__wrapped__())
        assert len(stamps) == 3
    finally:
        _numba.kernels_digest.cache_clear()


CALLER = """
import sys
from pathlib import Path
from dbn import _numba
root = Path(sys.argv[1])
_numba._ROOT = root
_numba.KERNEL_FILES = ("callee.py", "caller.py")
_numba._kernel_paths.cache_clear()
_numba.kernels_digest.cache_clear()
sys.path.insert(0, str(root))
import caller
print(caller.g())
"""


def test_a_cached_caller_follows_its_edited_callee(tmp_path):
    """A kernel that calls a kernel of another file, both cached: after the callee's file is edited, a new
    process runs the new callee (numba alone, stamping the caller with its own file, would run the
    cached caller with the old callee inside)."""
    import os
    import subprocess
    import sys

    (tmp_path / "callee.py").write_text("from dbn._numba import jit\n\n\n@jit\ndef f():\n    return 1\n")
    (tmp_path / "caller.py").write_text("from dbn._numba import jit\nfrom callee import f\n\n\n"
                                        "@jit\ndef g():\n    return f() + 10\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))

    def run() -> str:
        proc = subprocess.run([sys.executable, "-c", CALLER, str(tmp_path)], capture_output=True, text=True,
                              env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.strip()

    assert run() == "11"
    assert any((tmp_path / "cache").rglob("caller.g-*.nbi"))
    (tmp_path / "callee.py").write_text("from dbn._numba import jit\n\n\n@jit\ndef f():\n    return 2\n")
    assert run() == "12"
