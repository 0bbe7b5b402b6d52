"""The layer contract (DESIGN.md), enforced: every import of every module, parsed with ``ast``.

``vehicle`` imports neither ``estimators`` nor ``study``; ``estimators`` never imports ``study``
and, from ``vehicle``, only the parameter/contract layer (:data:`ESTIMATORS_MAY_USE`); the
contract layer itself imports only the contract layer, so importing it never loads the plant.
Imports count wherever they are: module level, inside functions, under ``TYPE_CHECKING``, and
``importlib.import_module("...")`` / ``__import__("...")`` with a literal name.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vehicle", "estimators", "study")

#: The parameter/contract layer of ``vehicle``: what ``estimators`` may import. A new vehicle
#: module is forbidden to the estimators until it is listed here (the allow-list is the point:
#: the plant, tyres, sensors, driver, manoeuvres and powertrain stay out). The shared contract
#: is the channels (``vehicle.channels``) and the parameter types: ``vehicle.config`` is how a
#: parameter type is declared and read (units, ranges, TOML), ``vehicle.params`` the types.
ESTIMATORS_MAY_USE = frozenset({
    "vehicle", "vehicle.channels", "vehicle.config", "vehicle.params",
    # The sensor-spec types (issue 13 item 1) and the fault layers they are built from.
    "vehicle.sensor_spec", "vehicle.faults",
    # The one-line errors of every entry point (the estimators' python -m tools too).
    "vehicle.errors",
})

#: Modules that break the contract today and are being fixed (issue 13, item 1). Strict xfail:
#: when the fix lands the case passes unexpectedly and fails CI, and the entry is removed.
KNOWN_OFFENDERS: dict[str, str] = {
    # estimators/model.py (vehicle.tyre) and estimators/noise.py (vehicle.sensors) were listed
    # here until est's fix for issue 13 item 1 landed; their strict xfail then failed as meant.
}


@dataclass(frozen=True)
class Violation:
    """One forbidden import: file, line and what it imports."""

    path: str
    line: int
    imported: str
    why: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: imports {self.imported} ({self.why})"


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(root: Path, dotted: str) -> bool:
    base = root.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def imports_of(root: Path, path: Path) -> list[tuple[int, str]]:
    """Every module ``path`` imports, as ``(line, dotted name)``, relative imports resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    this = _module_name(root, path)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                module = ".".join([*base_parts, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                # "from vehicle import tyre" imports the module vehicle.tyre.
                found.append((node.lineno, sub if _is_module(root, sub) else module))
        elif isinstance(node, ast.Call) and node.args:
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            arg = node.args[0]
            if name in ("import_module", "__import__") and isinstance(arg, ast.Constant) and (
                    isinstance(arg.value, str)):
                found.append((node.lineno, arg.value))
    return sorted(found)


def _top(dotted: str) -> str:
    return dotted.split(".")[0]


def violations(root: Path, path: Path) -> list[Violation]:
    """The forbidden imports of one module file under ``root``."""
    rel = path.relative_to(root).as_posix()
    layer = _top(_module_name(root, path))
    this = _module_name(root, path)
    out = []
    for line, name in imports_of(root, path):
        top = _top(name)
        if layer == "vehicle":
            if top in ("estimators", "study"):
                out.append(Violation(rel, line, name, "vehicle imports neither estimators "
                                                      "nor study"))
            elif this in ESTIMATORS_MAY_USE and top == "vehicle" and (
                    name not in ESTIMATORS_MAY_USE):
                out.append(Violation(rel, line, name, "the parameter/contract layer imports "
                                                      "only itself, never the simulator"))
        elif layer == "estimators":
            if top == "study":
                out.append(Violation(rel, line, name, "estimators never import study"))
            elif top == "vehicle" and name not in ESTIMATORS_MAY_USE:
                out.append(Violation(rel, line, name, "estimators use only "
                                     + ", ".join(sorted(ESTIMATORS_MAY_USE))))
    return out


def _module_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _cases():
    for path in _module_files():
        rel = path.relative_to(ROOT).as_posix()
        marks = ([pytest.mark.xfail(strict=True, reason=KNOWN_OFFENDERS[rel])]
                 if rel in KNOWN_OFFENDERS else [])
        yield pytest.param(path, id=rel, marks=marks)


@pytest.mark.parametrize("path", list(_cases()))
def test_module_keeps_to_its_layer(path):
    found = violations(ROOT, path)
    assert not found, "\n".join(map(str, found))


def test_the_typed_configuration_layer_imports_nothing_of_the_toolkit():
    # vehicle.config is the contract's parameter-type machinery: importing it must not load
    # another layer, nor any other vehicle module.
    found = [name for _, name in imports_of(ROOT, ROOT / "vehicle/config.py")
             if _top(name) in PACKAGES]
    assert found == []


def test_every_package_is_scanned():
    files = {p.relative_to(ROOT).as_posix() for p in _module_files()}
    for expected in ("vehicle/plant.py", "estimators/base.py", "study/cli.py",
                     "estimators/lstm/estimator.py"):
        assert expected in files
    assert set(KNOWN_OFFENDERS) <= files, "a known offender was renamed: update the list"


def _write(root: Path, rel: str, text: str) -> Path:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_checker_catches_deliberate_violations(tmp_path):
    for pkg in PACKAGES:
        _write(tmp_path, f"{pkg}/__init__.py", "")
    for mod in ("tyre", "sensors", "plant", "params", "channels", "config", "simulate"):
        _write(tmp_path, f"vehicle/{mod}.py", "")
    _write(tmp_path, "study/cli.py", "")
    bad = _write(tmp_path, "estimators/bad.py", "\n".join([
        "from typing import TYPE_CHECKING",
        "import vehicle.channels",                 # allowed
        "from vehicle.params import X",            # allowed
        "def f():",
        "    from vehicle.tyre import cornering_stiffness",   # inside a function
        "from vehicle import sensors",             # a module by from-import
        "if TYPE_CHECKING:",
        "    import vehicle.plant",
        "import importlib",
        "m = importlib.import_module('vehicle.simulate')",
        "from study import cli",
    ]))
    found = violations(tmp_path, bad)
    assert [(v.line, v.imported) for v in found] == [
        (5, "vehicle.tyre"), (6, "vehicle.sensors"), (8, "vehicle.plant"),
        (10, "vehicle.simulate"), (11, "study.cli")]
    upward = _write(tmp_path, "vehicle/plant.py", "def g():\n    import estimators.base\n")
    assert [v.imported for v in violations(tmp_path, upward)] == ["estimators.base"]
    leaky = _write(tmp_path, "vehicle/params.py", "from . import tyre\nfrom .config import a\n")
    assert [v.imported for v in violations(tmp_path, leaky)] == ["vehicle.tyre"]
    clean = _write(tmp_path, "estimators/good.py", "from .bad import f\nimport numpy\n")
    assert violations(tmp_path, clean) == []
