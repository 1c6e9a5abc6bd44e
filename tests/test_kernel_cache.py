"""The compiled kernels' cache is shared by every install of the same taskstack version (and precompile works).

numba would file a kernel's machine code under the absolute path of its source, so a second install (another
virtual environment, a non-editable install, a reinstall with another extra) compiled everything again;
:mod:`taskstack._kernel_cache` files it by version and module path instead, and numba still checks the source's
content. The test copies the package elsewhere, imports the copy in a fresh interpreter and counts numba
compilations while it solves a stack (the entry points the session's precompile compiled): none may happen. A copy
whose kernel sources differ anywhere must not find that cache: numba's own check looks at a kernel's file only,
and a kernel with another file's kernel compiled into it would load stale.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import taskstack
from taskstack._kernel_cache import kernel_cache_dir
from taskstack.precompile import is_compiled

_IGNORED = shutil.ignore_patterns("__pycache__", "envs", "policies")  # a non-editable install holds them

PROBE = r"""
import numpy as np
from numba.core import event
compiles = []
class Count(event.Listener):
    def on_start(self, e):
        compiles.append(e.data["dispatcher"].py_func.__qualname__)
    def on_end(self, e):
        pass
event.register("numba:compile", Count())
import taskstack as ts
assert ts.__file__.startswith(COPY), ts.__file__
class FakeRobot:
    nv, name, kinematics = 3, "fake", None
class Fixed(ts.Task):
    def __init__(self):
        super().__init__(3, "fixed")
    def compute(self, kin):
        I = ts.identity_weight(3)
        return ts.LeastSquaresTerm(np.eye(3), np.ones(3), I, I, np.ones(3), np.zeros(3))
stack = ts.TaskStack(FakeRobot(), [Fixed()], hard=[])  # the hierarchy's compiled step, without a URDF
assert stack.solve(None).ok
print("COMPILES", len(compiles), compiles)
"""


def _child_env(site: Path) -> dict:
    """A clean interpreter's environment that imports the copy in ``site``, on this session's cache root."""
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "HOME": str(Path.home())}
    if "TASKSTACK_CACHE_DIR" in os.environ:
        env["TASKSTACK_CACHE_DIR"] = os.environ["TASKSTACK_CACHE_DIR"]
    return env


def _run_copy(tmp_path: Path) -> str:
    """Import a copy of the package in a fresh interpreter on the shared cache; the kernels it compiled, as text."""
    env = _child_env(tmp_path / "site")
    copy = tmp_path / "site" / "taskstack"
    shutil.copytree(Path(taskstack.__file__).parent, copy, ignore=_IGNORED)
    code = PROBE.replace("COPY", repr(str(copy)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("COMPILES"))
    return line.split(" ", 2)[2]


def test_another_install_of_the_same_version_compiles_nothing(tmp_path):
    """A copy of the package in another place loads every kernel the session compiled from the shared cache."""
    assert is_compiled() and kernel_cache_dir(taskstack.__version__).is_dir()
    assert _run_copy(tmp_path) == "[]"


def test_an_edited_kernel_source_moves_every_kernel_to_a_new_cache(tmp_path):
    """numba checks a cached kernel against its own file only, and the hierarchy's level step (``stack/_kernels``)
    has the dual active set of ``solvers/_dual_active_set`` compiled into it: a copy that edits only that solver
    must not find the installed cache (it would load the level step with the old solver), while an unedited
    copy finds exactly it (the test above)."""
    probe = "import taskstack; from taskstack._kernel_cache import kernel_cache_dir; " \
            "print('DIR', kernel_cache_dir(taskstack.__version__))"

    def cache_dir_of(edit=None) -> str:
        site = tmp_path / ("edited" if edit else "plain")
        copy = site / "taskstack"
        shutil.copytree(Path(taskstack.__file__).parent, copy, ignore=_IGNORED)
        if edit is not None:
            edit(copy)
        out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                             cwd=tmp_path, env=_child_env(site))
        assert out.returncode == 0, out.stderr[-2000:]
        return next(ln for ln in out.stdout.splitlines() if ln.startswith("DIR ")).split(" ", 1)[1]

    def edit_solver(copy: Path):
        path = copy / "solvers" / "_dual_active_set.py"
        path.write_text(path.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")

    installed = str(kernel_cache_dir(taskstack.__version__))
    assert cache_dir_of() == installed
    assert cache_dir_of(edit_solver) != installed
