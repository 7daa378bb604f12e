"""The import graph of ``geo_transfer``: every module imports in a fresh interpreter, no module is in a cycle,
``models/`` does not import ``data/``, and the lower layers import only what is below them: ``geometry/`` nothing
of the project, ``matching/`` only ``geometry/``, the shared pair machinery ``data/pairs/`` no data set and no
command, a data set's folder no other data set's, the baselines no data set.

The graph is read from the source (``ast``), imports inside functions included: a lazy import keeps a cycle
from failing at import time, but the two modules still depend on each other.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

from conftest import ROOT

PACKAGE = ROOT / "geo_transfer"


def module_names(package: Path = PACKAGE) -> dict[str, Path]:
    """``{dotted module name: file}`` of every module of ``package`` (``__main__`` files left out)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__main__":
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """``{module: modules of the package it imports}``, from every ``import`` statement of its source."""
    modules = module_names(package)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the package ``level - 1`` above this one
                    anchor = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]  # a name may be a submodule
            else:
                continue
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: its strongly connected components of more than one module, sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_cycles_finds_hidden_and_long_cycles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"f"}, "f": {"e"}, "g": set()}
    assert cycles(graph) == [["a", "b", "c"], ["e", "f"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_imports_inside_functions(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("from pkg.sub.b import f\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from . import a\n    from ..sub import a as again\n")
    graph = import_graph(pkg)
    assert graph["pkg.sub.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.sub", "pkg.sub.a"}
    assert cycles(graph) == [["pkg.sub.a", "pkg.sub.b"]]


def test_no_import_cycle_in_the_package():
    assert cycles(import_graph()) == []


def test_models_do_not_import_the_data_package():
    # The network is built without the data modules: whatever both need lives below them (geometry/, errors).
    edges = sorted(f"{m} -> {t}" for m, targets in import_graph().items() if m.startswith("geo_transfer.models")
                   for t in targets if t == "geo_transfer.data" or t.startswith("geo_transfer.data."))
    assert edges == []


def test_every_module_imports_in_a_fresh_interpreter():
    names = sorted(module_names())
    code = "import importlib, sys\nfor name in sys.argv[1:]:\n    importlib.import_module(name)\n"
    result = subprocess.run([sys.executable, "-c", code, *names], cwd=ROOT, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]


DATASET_FOLDERS = ("kitti", "flyingthings", "imagenette", "planar", "sample")


def _edges(prefix: str, allowed) -> list[str]:
    """The edges from modules under ``prefix`` to project modules for which ``allowed(module, target)`` is false."""
    short = lambda name: name.removeprefix("geo_transfer.")  # noqa: E731
    return sorted(f"{short(m)} -> {short(t)}" for m, targets in import_graph().items()
                  if m == prefix or m.startswith(prefix + ".") for t in targets if not allowed(short(m), short(t)))


def _under(name: str, *rooms: str) -> bool:
    return any(name == r or name.startswith(r + ".") for r in rooms)


def test_geometry_imports_nothing_of_the_project():
    # Pure tensor / numpy functions: no data, no models, not even the error types.
    assert _edges("geo_transfer.geometry", lambda m, t: _under(t, "geometry")) == []


def test_matching_imports_only_geometry():
    assert _edges("geo_transfer.matching", lambda m, t: _under(t, "matching", "geometry")) == []


def test_the_pair_machinery_imports_no_data_set_and_no_command():
    assert _edges("geo_transfer.data.pairs",
                  lambda m, t: _under(t, "data.pairs", "matching", "geometry", "errors")) == []


def test_a_data_set_imports_the_shared_machinery_and_its_own_folder_only():
    # The one exception: data=sample's F module renders the scenes of data/planar/.
    def allowed(m: str, t: str) -> bool:
        own = ".".join(m.split(".")[:2])
        exception = own == "data.sample" and _under(t, "data.planar")
        return exception or _under(t, own, "data.pairs", "data.commands.check", "data.commands.release", "matching",
                                   "geometry", "errors", "progress")
    for folder in DATASET_FOLDERS:
        assert _edges(f"geo_transfer.data.{folder}", allowed) == []


def test_the_release_and_check_machinery_imports_no_data_set():
    # A data set's ``*_official`` module fills in a ``Release`` and the check's rows; only the command line
    # (commands/main.py, commands/prepare.py) sits above the data sets.
    for module in ("check", "release", "download", "fetch"):
        assert _edges(f"geo_transfer.data.commands.{module}",
                      lambda m, t: _under(t, "data.commands", "data.pairs", "errors")) == []


def test_baselines_import_no_data_set():
    assert _edges("geo_transfer.baselines",
                  lambda m, t: _under(t, "baselines", "data.pairs", "matching", "geometry", "errors")) == []


def test_the_run_lifecycle_is_imported_from_above_only():
    # run/ sits on top of models/, data/, geometry/, baselines/: they never import it. Two readers below it use a
    # few modules: results/ reads the run records and the keys that name a run (run.record, run.naming: no torch),
    # and data's prepare command composes a sweep's jobs (run.plan) and stores the maps of those that train on a
    # fixed backbone's maps, which takes the job's network (run.maps_cache, run.training.build_module).
    allowed = {"geo_transfer.results": {"geo_transfer.run.record", "geo_transfer.run.naming"},
               "geo_transfer.data.commands.prepare": {"geo_transfer.run.plan", "geo_transfer.run.maps_cache",
                                                      "geo_transfer.run.training"},  # before data: the first match
               "geo_transfer.data": {"geo_transfer.run.plan"}}
    edges = sorted(f"{m} -> {t}" for m, targets in import_graph().items() if not m.startswith("geo_transfer.run")
                   for t in targets if t == "geo_transfer.run" or t.startswith("geo_transfer.run.")
                   if t not in next((v for k, v in allowed.items() if m == k or m.startswith(k + ".")), set()))
    assert edges == []


def test_the_run_record_imports_only_the_error_types():
    record = import_graph()["geo_transfer.run.record"]
    assert record <= {"geo_transfer.errors", "geo_transfer.run"}, record


def third_party_imports(path: Path) -> set[str]:
    """The top-level names of every module ``path`` imports (``timm`` for ``from timm.data import x``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out


BACKBONES_PACKAGE = "geo_transfer.models.backbones"


def test_only_the_libraries_module_imports_timm_and_open_clip():
    importers = sorted(name for name, path in module_names().items()
                       if third_party_imports(path) & {"timm", "open_clip"})
    assert importers == [f"{BACKBONES_PACKAGE}.libraries"]


def test_the_backbones_package_is_entered_by_its_interface():
    """Outside ``models/backbones/`` the project imports the package (its ``__init__``), never one of its modules;
    inside, the package imports nothing of the project but the error types and the freezing rule."""
    graph = import_graph()
    inside = {m for m in graph if m.startswith(BACKBONES_PACKAGE + ".")}
    assert f"{BACKBONES_PACKAGE}.registry" in inside and f"{BACKBONES_PACKAGE}.factory" in inside
    reaching_in = sorted(f"{m} -> {t}" for m, targets in graph.items() if m != BACKBONES_PACKAGE and m not in inside
                         for t in targets & inside)
    assert reaching_in == []
    outward = {t for m in inside | {BACKBONES_PACKAGE} for t in graph[m]} - inside - {BACKBONES_PACKAGE}
    assert outward == {"geo_transfer.errors", "geo_transfer.models.freezing"}
