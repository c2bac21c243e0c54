"""What each package may import, read from the source (``docs/architecture.md``).

Every module of ``exo_hil`` and ``firmware_sim`` is parsed with :mod:`ast` and every
import statement in it counts: at module level, inside a function (a lazy import is
still a dependency) and under ``TYPE_CHECKING`` (a type is a dependency too). The
rules:

- ``exo_hil.config`` imports nothing from ``firmware_sim``;
- ``exo_hil.profiles`` imports nothing from ``exo_hil.runtime`` (the runtime picks the
  profile);
- ``firmware_sim`` imports nothing from ``exo_hil.runtime``, ``exo_hil.control``,
  ``exo_hil.conformance`` or ``exo_hil.config.schema`` (it takes its own
  ``firmware_sim.spec.ExoskeletonSpec``, not the whole ``Config``);
- ``exo_hil.control`` imports the standard library, numpy, the QP backends and
  ``exo_hil.errors``, nothing else;
- no cycle between packages, and none between the modules of one package, except the
  ones listed below with the reason they stay (each exception must still be needed).
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOPS = ("exo_hil", "firmware_sim")

#: package -> packages it must never import
FORBIDDEN = {
    "exo_hil.config": ("firmware_sim",),
    # the runtime picks the profile; the masters (exo_master.py beside cia402's and
    # moteus's) and the exo profile's startup check live under exo_hil.profiles
    "exo_hil.profiles": ("exo_hil.runtime",),
    # the virtual exoskeleton reads its own narrow config (firmware_sim.spec), built
    # from the whole Config by exo_hil.runtime.exoskeleton_spec
    "firmware_sim": (
        "exo_hil.runtime",
        "exo_hil.control",
        "exo_hil.conformance",
        "exo_hil.config.schema",
    ),
}
#: what exo_hil.control may import besides the standard library and itself
#: numba: the compiled ASMC regressor (exo_hil.control.regressor_jit), a numeric kernel
CONTROL_ALLOWED = ("numpy", "numba", "piqp", "exo_hil.errors")

#: package edges that close a cycle and stay, with why (none is left)
KNOWN_PACKAGE_CYCLE_EDGES: dict[tuple[str, str], str] = {}
#: module edges that close a cycle inside one package and stay, with why
KNOWN_MODULE_CYCLE_EDGES: dict[tuple[str, str], str] = {}


@dataclass(frozen=True)
class Import:
    """One imported module name, where it is imported."""

    importer: str
    target: str
    line: int


def _modules(root: Path) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package ``__init__``)."""
    found: dict[str, tuple[Path, bool]] = {}
    for top in TOPS:
        for path in sorted((root / top).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            found[".".join(parts)] = (path, is_package)
    return found


def _imports(
    name: str, path: Path, is_package: bool, known: Mapping[str, object]
) -> Iterator[Import]:
    """Every module ``name`` imports, by absolute name (``from X import m`` of a module
    ``X.m`` is an import of ``X.m``)."""
    here = name if is_package else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(name, alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            modules = [f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in known]
            if len(modules) < len(node.names):  # a name defined in ``target`` itself
                yield Import(name, target, node.lineno)
            yield from (Import(name, m, node.lineno) for m in modules)


def all_imports(root: Path = ROOT) -> list[Import]:
    """Every import of every module of the two packages."""
    known = _modules(root)
    return [imp for name, (p, pkg) in known.items() for imp in _imports(name, p, pkg, known)]


def package_of(module: str) -> str:
    """The unit the package rules speak of: ``firmware_sim``, ``exo_hil.<sub>`` (a
    subpackage or a top-level module such as ``exo_hil.errors``) or ``exo_hil``."""
    parts = module.split(".")
    if parts[0] == "firmware_sim":
        return "firmware_sim"
    return ".".join(parts[:2])


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _ours(module: str) -> bool:
    return module.split(".")[0] in TOPS


def cycle_edges(edges: Iterable[tuple[str, str]]) -> set[tuple[str, str]]:
    """The edges ``a -> b`` that lie on a cycle (``a`` is reachable again from ``b``)."""
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        if a != b:
            graph.setdefault(a, set()).add(b)

    def reaches(start: str, goal: str) -> bool:
        seen, todo = {start}, [start]
        while todo:
            for nxt in graph.get(todo.pop(), ()):
                if nxt == goal:
                    return True
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return False

    return {(a, b) for a, targets in graph.items() for b in targets if reaches(b, a)}


def _package_edges(imports: Iterable[Import]) -> dict[tuple[str, str], list[Import]]:
    edges: dict[tuple[str, str], list[Import]] = {}
    for imp in imports:
        if _ours(imp.target) and package_of(imp.importer) != package_of(imp.target):
            edges.setdefault((package_of(imp.importer), package_of(imp.target)), []).append(imp)
    return edges


def _module_edges(imports: Iterable[Import], known: Mapping[str, object]) -> set[tuple[str, str]]:
    """Edges between the modules of one package; a package's ``__init__`` importing its
    own submodules (to re-export or register them) is left out: every submodule
    depends on its package anyway, so those would be cycles by construction."""
    return {
        (i.importer, i.target)
        for i in imports
        if i.target in known
        and package_of(i.importer) == package_of(i.target)
        and not i.target.startswith(i.importer + ".")
    }


def _show(imports: Iterable[Import]) -> str:
    return "; ".join(f"{i.importer}:{i.line} imports {i.target}" for i in imports)


@pytest.fixture(scope="module")
def imports() -> list[Import]:
    return all_imports()


def test_the_parser_sees_the_whole_tree(imports: list[Import]) -> None:
    known = _modules(ROOT)
    assert {"exo_hil.config.schema", "firmware_sim.drive", "exo_hil.control.mfacc"} <= set(known)
    importers = {i.importer for i in imports}
    assert "exo_hil.runtime.session" in importers and "firmware_sim.drive" in importers
    # a lazy import inside a function counts (the busload command's codec)
    assert any(
        i.importer == "exo_hil.cli.busload" and i.target == "exo_hil.can.codec" for i in imports
    )


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_a_package_imports_nothing_it_must_not(package: str, imports: list[Import]) -> None:
    bad = [
        i
        for i in imports
        if _within(i.importer, package) and any(_within(i.target, f) for f in FORBIDDEN[package])
    ]
    assert not bad, f"{package} must not import {', '.join(FORBIDDEN[package])}: {_show(bad)}"


def test_control_imports_only_numpy_numba_the_qp_backends_and_errors(imports: list[Import]) -> None:
    def allowed(target: str) -> bool:
        top = target.split(".")[0]
        return (
            top in sys.stdlib_module_names
            or _within(target, "exo_hil.control")
            or any(_within(target, a) for a in CONTROL_ALLOWED)
        )

    bad = [i for i in imports if _within(i.importer, "exo_hil.control") and not allowed(i.target)]
    assert not bad, f"exo_hil.control may import only {', '.join(CONTROL_ALLOWED)}: {_show(bad)}"


def test_no_cycle_between_packages(imports: list[Import]) -> None:
    edges = _package_edges(imports)
    known = set(KNOWN_PACKAGE_CYCLE_EDGES)
    new = sorted(cycle_edges(set(edges) - known))
    assert not new, "package cycle through " + " | ".join(
        f"{a} -> {b} ({_show(edges[a, b][:3])})" for a, b in new
    )
    stale = sorted(known - cycle_edges(edges))
    assert not stale, f"no longer a cycle: remove {stale} from KNOWN_PACKAGE_CYCLE_EDGES"


def test_no_cycle_between_the_modules_of_a_package(imports: list[Import]) -> None:
    edges = _module_edges(imports, _modules(ROOT))
    known = set(KNOWN_MODULE_CYCLE_EDGES)
    new = sorted(cycle_edges(edges - known))
    assert not new, "module cycle through " + " | ".join(f"{a} -> {b}" for a, b in new)
    stale = sorted(known - cycle_edges(edges))
    assert not stale, f"no longer a cycle: remove {stale} from KNOWN_MODULE_CYCLE_EDGES"


def test_the_cycle_finder_finds_cycles_and_only_them() -> None:
    assert cycle_edges([("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")]) == {
        ("a", "b"),
        ("b", "c"),
        ("c", "a"),
    }
    assert cycle_edges([("a", "b"), ("b", "c"), ("a", "c")]) == set()


def test_relative_and_lazy_imports_are_resolved(tmp_path: Path) -> None:
    pkg = tmp_path / "exo_hil" / "pkg"
    pkg.mkdir(parents=True)
    (tmp_path / "exo_hil" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from . import b\n")
    (pkg / "a.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from .b import X\n"
        "def f():\n    from ..other import y\n"
    )
    (pkg / "b.py").write_text("import exo_hil.pkg.a\n")
    (tmp_path / "firmware_sim").mkdir()
    found = {(i.importer, i.target) for i in all_imports(tmp_path)}
    assert ("exo_hil.pkg", "exo_hil.pkg") not in found  # ``from . import b`` imports b
    assert {
        ("exo_hil.pkg", "exo_hil.pkg.b"),
        ("exo_hil.pkg.a", "exo_hil.pkg.b"),
        ("exo_hil.pkg.a", "exo_hil.other"),
        ("exo_hil.pkg.b", "exo_hil.pkg.a"),
    } <= found
