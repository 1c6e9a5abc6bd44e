"""Sphinx configuration of taskstack's documentation: the README, the design document and the API reference.

Build (warnings are errors)::

    pip install -e ".[docs]"
    python -m sphinx -W --keep-going -E -b html docs docs/_build/html   # then open docs/_build/html/index.html

The API reference is generated from the docstrings (Google style, read by napoleon). ``API``
below is the one list of documented modules: every page of the reference is written from it
when the build starts, and the build fails if a public module of ``PACKAGES`` is missing from it
(so a new or renamed module cannot go undocumented).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import pkgutil
import re
import sys
from pathlib import Path

from sphinx.pycode import ModuleAnalyzer

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))  # document the sources next to this file, installed or not

project = "taskstack"
author = "the taskstack authors"
copyright = "taskstack authors"  # noqa: A001 - Sphinx's name

#: The packages whose public modules (names without a leading underscore) must all be documented.
PACKAGES = ("taskstack", "taskstack.envs", "taskstack.policies")

#: The API reference: page name → (title, intro, modules). A package module is shown by its
#: docstring only (its names are documented where they are defined, in the modules after it).
API: dict[str, tuple[str, str, list[str]]] = {
    "taskstack": ("Top-level API", "Everything a controller needs is importable from ``taskstack``; "
                  "the table links each name to its documentation in the module that defines it.", ["taskstack"]),
    "robots": ("Robots and kinematics", "", ["taskstack.robots", "taskstack.kinematics"]),
    "tasks": ("Task terms", "Equality-type terms: each returns a weighted least-squares term on q̈.",
              ["taskstack.tasks", "taskstack.tasks.base", "taskstack.tasks.task_points", "taskstack.tasks.reach",
               "taskstack.tasks.se3", "taskstack.tasks.posture", "taskstack.tasks.gaze", "taskstack.tasks.com"]),
    "inequalities": ("Constraints and inequality terms", "",
                     ["taskstack.constraints", "taskstack.inequalities", "taskstack.torque_limits"]),
    "stack": ("Stacks and modes", "Strict hierarchy (1.9) and soft weighting (1.10).",
              ["taskstack.stack", "taskstack.stack.levels", "taskstack.stack.task_stack", "taskstack.controller"]),
    "solvers": ("QP back-ends", "", ["taskstack.solvers", "taskstack.solvers.backends", "taskstack.solvers.certificate"]),
    "reference": ("Independent reference", "A slow solution of the same stack by other methods, to check the fast one against.",
                  ["taskstack.reference"]),
    "collision": ("Collision avoidance", "",
                  ["taskstack.collision", "taskstack.collision.shapes", "taskstack.collision.obstacles",
                   "taskstack.collision.geometry", "taskstack.collision.pairs", "taskstack.collision.tables",
                   "taskstack.collision.distance"]),
    "switching": ("Switching", "", ["taskstack.switching"]),
    "simulation": ("Simulation", "The kinematic double integrator the controllers run on without a simulator.",
                   ["taskstack.simulation"]),
    "precompile": ("Compiled kernels", "Compiling the per-step kernels ahead of the first control step, once per "
                   "machine.", ["taskstack.precompile"]),
    "analysis": ("Analysis and reproductions", "Trajectory metrics, and the thesis results they reproduce.",
                 ["taskstack.analysis", "taskstack.reproductions", "taskstack.reproductions.reference_reach",
                  "taskstack.reproductions.priorities"]),
    "exceptions": ("Exceptions", "", ["taskstack.exceptions"]),
    "envs": ("Environments", "The Gymnasium ids, their spaces and keyword arguments.",
             ["taskstack.envs", "taskstack.envs.core", "taskstack.envs.reach", "taskstack.envs.scenes", "taskstack.envs.stacks", "taskstack.envs.stress", "taskstack.envs.tracking", "taskstack.envs.world"]),
    "policies": ("Policies", "", ["taskstack.policies", "taskstack.policies.scripted", "taskstack.policies.residual", "taskstack.policies.sb3",
                                  "taskstack.policies.evaluation", "taskstack.policies.sweep", "taskstack.policies.aggregate"]),
}

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "sweep", "stress"]  # data folders: the sweep's and the stress run's committed outputs
myst_heading_anchors = 3  # README links like (#benchmarks) resolve to their headings


def _absent(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return True
    return False


#: Optional dependencies of documented modules (taskstack.policies.sb3 needs Stable-Baselines3 and torch, the
#: [rl] extra): mocked when absent, so that the [docs] extra alone builds the reference.
autodoc_mock_imports = [m for m in ("torch", "stable_baselines3") if _absent(m)]

autodoc_default_options = {"members": True, "show-inheritance": True, "member-order": "bysource"}
autodoc_typehints = "description"  # types go next to the argument descriptions, signatures stay short
autodoc_typehints_description_target = "documented"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False

html_theme = "furo"
html_title = "taskstack"


def _public_modules() -> list[str]:
    found = []
    for package in PACKAGES:
        module = importlib.import_module(package)
        found.append(package)
        for info in pkgutil.walk_packages(module.__path__, prefix=f"{package}."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                found.append(info.name)
    return found


def _check_coverage() -> None:
    listed = [m for _, _, modules in API.values() for m in modules]
    duplicated = sorted({m for m in listed if listed.count(m) > 1})
    missing = sorted(set(_public_modules()) - set(listed))  # (a wheel install finds the envs twice: a set)
    unknown = [m for m in listed if importlib.util.find_spec(m) is None]  # found, not imported (see mocks)
    problems = []
    if missing:
        problems.append(f"public modules not in docs/conf.py API: {missing}")
    if unknown:
        problems.append(f"modules in docs/conf.py API that do not exist: {unknown}")
    if duplicated:
        problems.append(f"modules listed twice in docs/conf.py API: {duplicated}")
    if problems:
        raise RuntimeError("; ".join(problems))


def _is_package(name: str) -> bool:
    return importlib.util.find_spec(name).submodule_search_locations is not None


def _summary(obj) -> str:
    """The first line of ``obj``'s docstring."""
    doc = inspect.getdoc(obj) or ""
    return doc.splitlines()[0] if doc else ""


def _assigning_module(name: str) -> str:
    """The documented module whose source assigns the top-level constant ``name``."""
    pattern = re.compile(rf"^{re.escape(name)}\s*(:[^=]*)?=", re.MULTILINE)
    for module in _defining_modules():
        if pattern.search(Path(importlib.util.find_spec(module).origin).read_text(encoding="utf-8")):
            return module
    raise RuntimeError(f"no module in docs/conf.py API assigns taskstack.{name}")


def _top_level_table() -> str:
    """A list-table of the names ``taskstack`` exports, each linked to where it is defined."""
    import taskstack

    rows = []
    for name in sorted(taskstack.__all__, key=str.lower):
        obj = getattr(taskstack, name)
        if inspect.ismodule(obj):
            continue
        if inspect.isclass(obj):
            role = "exc" if issubclass(obj, BaseException) else "class"
            target, summary = f"{obj.__module__}.{obj.__qualname__}", _summary(obj)
        elif inspect.isfunction(obj):
            role, target, summary = "func", f"{obj.__module__}.{obj.__qualname__}", _summary(obj)
        else:  # a constant: its ``#:`` comment, where the module assigns it
            module = _assigning_module(name)
            comment = ModuleAnalyzer.for_module(module).find_attr_docs().get(("", name), [""])
            role, target, summary = "data", f"{module}.{name}", comment[0]
        rows.append(f"   * - :py:{role}:`taskstack.{name} <{target}>`\n     - {summary}")
    head = ".. list-table::\n   :header-rows: 1\n   :widths: 35 65\n\n   * - name\n     - summary\n"
    return head + "\n".join(rows) + "\n"


def _defining_modules() -> list[str]:
    return [m for _, _, modules in API.values() for m in modules if not _is_package(m)]


def _write_api_pages() -> None:
    out = DOCS / "api"
    out.mkdir(exist_ok=True)
    toc = []
    for page, (title, intro, modules) in API.items():
        lines = [title, "=" * len(title), ""]
        if intro:
            lines += [intro, ""]
        for module in modules:
            heading = f"``{module}``"
            lines += [heading, "-" * len(heading), ""]
            if _is_package(module):
                lines += [f".. automodule:: {module}", "   :no-members:", ""]
                if module == "taskstack":
                    lines += [_top_level_table(), ""]
            else:
                lines += [f".. automodule:: {module}", ""]
        text = "\n".join(lines)
        path = out / f"{page}.rst"
        if not path.exists() or path.read_text(encoding="utf-8") != text:  # unchanged pages stay cached
            path.write_text(text, encoding="utf-8")
        toc.append(f"   {page}")
    for stale in set(out.glob("*.rst")) - {out / f"{p}.rst" for p in API} - {out / "index.rst"}:
        stale.unlink()
    index = "API reference\n=============\n\n.. toctree::\n   :maxdepth: 2\n\n" + "\n".join(toc) + "\n"
    index_path = out / "index.rst"
    if not index_path.exists() or index_path.read_text(encoding="utf-8") != index:
        index_path.write_text(index, encoding="utf-8")


def _skip_generated_members(app, what, name, obj, skip, options):
    """Skip what NamedTuple generates (its fields are described in the class's ``Attributes:``)."""
    doc = getattr(obj, "__doc__", None) or ""
    if doc.startswith("Alias for field number") or (name == "__new__" and doc.startswith("Create new instance of")):
        return True
    return None


def _defined_at(target: str, module: str | None):
    """Where the object named ``target`` (seen from ``module``) is defined: ``"pkg.mod.Name"``, or None.

    Docstrings name things as they import them: ``taskstack.TaskStack`` (a re-export) or
    ``TaskPoints`` (imported into the module that mentions it); autodoc documents them where they are
    defined (``taskstack.stack.TaskStack``, ``taskstack.tasks.task_points.TaskPoints``).
    """
    parts = target.split(".")
    candidates = [(parts[:i], parts[i:]) for i in range(len(parts), 0, -1)]
    if module:
        candidates += [(module.split("."), parts)]
    for mod_parts, attrs in candidates:
        try:
            obj = importlib.import_module(".".join(mod_parts))
        except ImportError:
            continue
        try:
            for attr in attrs:
                owner, obj = obj, getattr(obj, attr)
        except AttributeError:
            continue
        if inspect.isclass(obj) or inspect.isfunction(obj):
            if getattr(obj, "__module__", "").split(".")[0] in PACKAGES:
                return f"{obj.__module__}.{obj.__qualname__}"
        elif inspect.ismodule(obj):
            return obj.__name__
        elif attrs and inspect.isclass(owner) and owner.__module__.split(".")[0] in PACKAGES:
            return f"{owner.__module__}.{owner.__qualname__}.{attrs[-1]}"  # a method or attribute
        return None
    return None


def _resolve_reexports(app, env, node, contnode):
    """Resolve a Python cross-reference that names an object by a re-export or an import (see
    :func:`_defined_at`); other unresolved references stay as they are."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"]
    real = _defined_at(target, node.get("py:module"))
    if real is None or real == target:
        return None
    node = node.deepcopy()
    node["reftarget"] = real
    return env.domains["py"].resolve_xref(env, node["refdoc"], app.builder, node["reftype"], real, node, contnode)


_PROSE: dict[str, list[str]] = {}


def _keep_prose(app, what, name, obj, options, lines):
    """Before napoleon: remember a data, attribute or property docstring (the project writes them as prose)."""
    if what in ("data", "attribute", "property"):
        _PROSE[name] = list(lines)


def _restore_prose(app, what, name, obj, options, lines):
    """After napoleon: put the prose back. Napoleon reads ``"text: more"`` in such a docstring as
    ``"type: description"``, which turns ``#: Where the action puts the reference: anywhere ...``
    or a property's ``True for spheres and capsules: ...`` into a type annotation."""
    if what in ("data", "attribute", "property") and name in _PROSE:
        lines[:] = _PROSE.pop(name)


def setup(app):
    _check_coverage()
    _write_api_pages()
    app.connect("autodoc-skip-member", _skip_generated_members)
    app.connect("missing-reference", _resolve_reexports)
    app.connect("autodoc-process-docstring", _keep_prose, priority=100)  # napoleon's runs at 500
    app.connect("autodoc-process-docstring", _restore_prose, priority=900)
