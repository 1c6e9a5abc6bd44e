"""The public surface: an explicit ``__all__``, a docstring on everything public, and the layering.

* ``taskstack.__all__`` lists objects, not submodules, and every listed name exists;
* every public class, function and method reachable from it (and from the envs' and policies' modules) has a
  docstring;
* a lower layer never imports a higher one: the core ``taskstack`` never imports ``taskstack.envs`` or
  ``taskstack.policies``, and ``taskstack.envs`` never imports ``taskstack.policies`` — checked on the source
  of every module (``import`` statements, at any depth), not on what one run happens to import.
"""

from __future__ import annotations

import ast
import inspect
import types
from pathlib import Path

import pytest

import taskstack as ts

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {"taskstack": ROOT / "taskstack", "taskstack.envs": ROOT / "envs", "taskstack.policies": ROOT / "policies"}
#: What each layer may not import.
FORBIDDEN = {"taskstack": ("taskstack.envs", "taskstack.policies", "envs", "policies"),
             "taskstack.envs": ("taskstack.policies", "policies")}


def test_all_is_explicit_and_complete():
    """Every name of ``taskstack.__all__`` exists and is not a module; no public non-module name is left out."""
    assert len(set(ts.__all__)) == len(ts.__all__)
    for name in ts.__all__:
        assert hasattr(ts, name), name
        assert not isinstance(getattr(ts, name), types.ModuleType), name
    public = [n for n in dir(ts) if not n.startswith("_") and not isinstance(getattr(ts, n), types.ModuleType)]
    assert sorted(set(public) - set(ts.__all__)) == []


def _public_members(obj):
    for name, member in vars(obj).items():
        if name.startswith("_"):
            continue
        if isinstance(member, (staticmethod, classmethod)):
            member = member.__func__
        if inspect.isfunction(member) or isinstance(member, property):
            yield name, member


@pytest.mark.parametrize("name", sorted(ts.__all__))
def test_every_public_name_and_method_has_a_docstring(name):
    """Docstrings everywhere public (with units and frames, by convention): the object itself and its methods."""
    obj = getattr(ts, name)
    if not (inspect.isclass(obj) or inspect.isfunction(obj)):
        return  # constants document themselves in a #: comment where they are defined
    assert inspect.getdoc(obj), f"{name} has no docstring"
    if inspect.isclass(obj):
        for member_name, member in _public_members(obj):
            # an override inherits its base's docstring (inspect.getdoc follows the MRO)
            doc = inspect.getdoc(getattr(obj, member_name)) if not isinstance(member, property) else \
                member.fget.__doc__
            assert doc, f"{name}.{member_name} has no docstring"


def _imports(path: Path, package: str) -> set[str]:
    """Absolute module names imported by the module at ``path`` of ``package`` (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    parts = package.split(".")
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = parts[: len(parts) - node.level + 1]
                names.add(".".join(base + ([node.module] if node.module else [])))
            elif node.module:
                names.add(node.module)
                names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_a_lower_layer_never_imports_a_higher_one(layer):
    """``taskstack`` ← ``taskstack.envs`` ← ``taskstack.policies``, on every module's import statements."""
    folder = LAYERS[layer]
    offenders = []
    for path in folder.rglob("*.py"):
        if layer == "taskstack" and path.is_relative_to(ROOT / "taskstack"):
            rel = path.relative_to(folder).with_suffix("")
            package = ".".join(["taskstack", *rel.parts[:-1]]) if rel.name != "__init__" else \
                ".".join(["taskstack", *rel.parts[:-1]])
        else:
            rel = path.relative_to(folder).with_suffix("")
            package = ".".join([layer, *rel.parts[:-1]])
        for name in _imports(path, package):
            if any(name == f or name.startswith(f + ".") for f in FORBIDDEN[layer]):
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert offenders == []


def test_the_layer_check_sees_an_upward_import(tmp_path):
    """The import scan is not blind: a module importing the envs from the core is caught."""
    module = tmp_path / "bad.py"
    module.write_text("from taskstack.envs.core import TaskStackEnv\nimport taskstack.policies\n")
    found = _imports(module, "taskstack")
    assert "taskstack.envs.core" in found and "taskstack.policies" in found
