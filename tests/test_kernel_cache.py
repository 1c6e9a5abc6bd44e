"""The compiled kernels' cache is shared by every install of the same taskstack version (and precompile works).

numba would file a kernel's machine code under the absolute path of its source, so a second install (another
virtual environment, a non-editable install, a reinstall with another extra) compiled everything again;
:mod:`taskstack._kernel_cache` files it by version and module path instead, and numba still checks the source's
content. The test copies the package elsewhere, imports the copy in a fresh interpreter and counts numba
compilations while it solves a stack (the entry points the session's precompile compiled): none may happen. A copy whose kernel
source differs must compile (the content check is not bypassed).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import taskstack
from taskstack._kernel_cache import kernel_cache_dir
from taskstack.precompile import is_compiled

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
if EDITED:
    panda = ts.load_robot("panda")
    ts.JointBounds(panda, 0.01).compute(panda.update(np.zeros(7), np.zeros(7)))
print("COMPILES", len(compiles), compiles)
"""


def _run_copy(tmp_path: Path, edit=None) -> str:
    """Import a copy of the package (``edit``-ed) in a fresh interpreter; the kernels it compiled, as text.

    An edited copy runs on a copy of the shared cache: its recompilations must not overwrite the entries of
    the installed package (numba replaces an index whose source stamp differs)."""
    env = {"PYTHONPATH": str(tmp_path / "site"), "PATH": "/usr/bin:/bin", "HOME": str(Path.home())}
    if edit is not None:
        cache = tmp_path / "cache"
        shutil.copytree(kernel_cache_dir(taskstack.__version__), cache / "kernels" / taskstack.__version__)
        env["TASKSTACK_CACHE_DIR"] = str(cache)
    copy = tmp_path / "site" / "taskstack"
    shutil.copytree(Path(taskstack.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__", "envs",
                                                                                         "policies"))
    if edit is not None:
        edit(copy)
    code = PROBE.replace("COPY", repr(str(copy))).replace("EDITED", repr(edit is not None))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                         cwd=tmp_path, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("COMPILES"))
    return line.split(" ", 2)[2]


def test_another_install_of_the_same_version_compiles_nothing(tmp_path):
    """A copy of the package in another place loads every kernel the session compiled from the shared cache."""
    assert is_compiled() and kernel_cache_dir(taskstack.__version__).is_dir()
    assert _run_copy(tmp_path) == "[]"


def test_an_edited_kernel_source_compiles_again(tmp_path):
    """The cache is keyed by content too: a copy whose joint-bound kernel differs (one comment line) compiles it
    instead of loading a stale one, while the unchanged hierarchy kernels still load."""

    def edit(copy: Path):
        path = copy / "_joint_bound_kernels.py"
        path.write_text(path.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")

    compiled = _run_copy(tmp_path, edit)
    assert "joint_acceleration_bounds" in compiled and "'run'" not in compiled
