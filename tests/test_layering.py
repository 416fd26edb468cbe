"""Layering of the code: data_schema has no import circle and keeps its layers, the packages
keep theirs (studies -> rve_sampling, surrogate -> coupled -> data_schema) and no module takes
part in an import circle, no module imports another's private (underscore) names, the
invariants of eqs. 7-8 have one home, no product module is over 600 lines, and studies/ at
its top holds only packages, data folders, cli.py and __init__.py.

Static (AST) scans of the project tree; nothing here imports the scanned modules except the
fresh-interpreter imports of data_schema's own modules.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("coupled", "data_schema", "rve_sampling", "surrogate", "studies")

# data_schema's layers, lowest first (its __init__ docstring, docs/data_schema.md): a module
# imports only modules of lower layers
SCHEMA_LAYERS = (("invariants", "errors", "variables"), ("_checks", "_journal"),
                 ("records", "datasets"), ("validate",), ("history", "results"),
                 ("__init__", "__main__"))

# imports of private names that exist outside data_schema today, to be removed (issue 11);
# the scan fails on any other one
KNOWN_PRIVATE_IMPORTS: set[str] = set()

# the project's packages by layer, lowest first: a module imports only from its own package
# or a lower layer (coupled never imports rve_sampling: a packing is prepared above it)
PACKAGE_LAYERS = (("data_schema",), ("coupled",), ("rve_sampling", "surrogate"), ("studies",))

# imports that close an import circle today, each to be removed (then taken off this list:
# an entry that no longer closes a circle fails); "importer -> imported" (modules)
KNOWN_CIRCLE_IMPORTS_TODO: dict[str, str] = {}

# the longest a product module may be (tests excluded)
MAX_LINES = 600
# modules over MAX_LINES today, each to be split (then taken off this list: an entry that
# is no longer over MAX_LINES fails)
LONG_MODULES_TODO: dict[str, str] = {}

# what the top of studies/ holds besides packages and data folders (folders without Python)
STUDIES_TOP_FILES = {"__init__.py", "cli.py"}

# the invariants of eqs. 7-8 are defined in data_schema/invariants.py only
INVARIANT_FUNCTIONS = ("mean_stress", "deviatoric_stress", "volumetric_strain",
                       "deviatoric_strain", "stress_invariants", "axial_deviator",
                       "deviator_signed", "deviator", "symmetric")


def project_files():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def module_of(path: Path) -> tuple[str, bool]:
    """(dotted module name, whether it is a package __init__) of a file in the tree."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts.pop()
    return ".".join(parts), is_package


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def imports(path: Path):
    """(line, absolute module, imported names or None for ``import m``) of every import,
    top-level or inside functions."""
    module, is_package = module_of(path)
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, None
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[:len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            yield node.lineno, base, [a.name for a in node.names]


def is_module(dotted: str) -> bool:
    p = ROOT.joinpath(*dotted.split("."))
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def private_import_violations() -> set[str]:
    """``file: import`` of every import of an underscore name of another module. A private
    module (``_journal``) may be imported inside its own package only."""
    found = set()
    for path in project_files():
        importer, _ = module_of(path)
        rel = path.relative_to(ROOT).as_posix()

        def inside(owner: str) -> bool:
            return importer == owner or importer.startswith(owner + ".")

        for _, base, names in imports(path):
            parts = base.split(".")
            for i, part in enumerate(parts):
                if is_private(part) and not inside(".".join(parts[:i])):
                    found.add(f"{rel}: import from private module {base}")
            for name in names or ():
                if not is_private(name):
                    continue
                if is_module(f"{base}.{name}") and inside(base):
                    continue  # a package-private module, from inside its package
                found.add(f"{rel}: from {base} import {name}")
    return found


def schema_import_graph() -> dict[str, set[str]]:
    """data_schema module -> the data_schema modules it imports (anywhere in the file)."""
    graph = {}
    for path in sorted((ROOT / "data_schema").glob("*.py")):
        name = path.stem
        deps = set()
        for _, base, names in imports(path):
            if base == "data_schema":
                deps.update(n for n in names or () if is_module(f"data_schema.{n}"))
            elif base.startswith("data_schema."):
                deps.add(base.split(".")[1])
        deps.discard(name)
        graph[name] = deps
    return graph


def test_data_schema_has_no_import_circle_and_keeps_its_layers():
    graph = schema_import_graph()
    layer = {m: i for i, group in enumerate(SCHEMA_LAYERS) for m in group}
    assert set(graph) == set(layer), "a data_schema module missing from SCHEMA_LAYERS"
    upward = [f"{a} imports {b}" for a, deps in graph.items() for b in deps
              if layer[b] >= layer[a]]
    assert not upward, f"imports against the layers {SCHEMA_LAYERS}: {upward}"

    def cycle_from(node, path):
        for nxt in graph[node]:
            if nxt in path:
                return path[path.index(nxt):] + [nxt]
            found = cycle_from(nxt, path + [nxt])
            if found:
                return found
        return None

    cycles = [c for m in graph if (c := cycle_from(m, [m]))]
    assert not cycles, f"import circles: {cycles}"


@pytest.mark.parametrize("module", sorted(p.stem for p in (ROOT / "data_schema").glob("*.py")
                                          if p.stem not in ("__init__", "__main__")))
def test_each_data_schema_module_imports_in_a_fresh_interpreter(module):
    r = subprocess.run([sys.executable, "-W", "error", "-c", f"import data_schema.{module}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_data_schema_imports_no_private_names():
    found = {v for v in private_import_violations() if v.startswith("data_schema/")}
    assert not found, sorted(found)


def test_no_module_imports_private_names_of_another():
    found = private_import_violations()
    new = found - KNOWN_PRIVATE_IMPORTS
    assert not new, f"new imports of private names: {sorted(new)}"
    if found:
        pytest.xfail(f"known imports of private names, outside data_schema: {sorted(found)}")


def test_invariants_have_one_home():
    defined = []
    for path in project_files():
        rel = path.relative_to(ROOT).as_posix()
        if rel == "data_schema/invariants.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and node.name in INVARIANT_FUNCTIONS:
                defined.append(f"{rel}:{node.lineno} def {node.name}")
    assert not defined, f"invariants defined outside data_schema/invariants.py: {defined}"
    importers = [f"{path.relative_to(ROOT).as_posix()}:{line}"
                 for path in [*project_files(), *sorted((ROOT / "tests").glob("*.py"))]
                 for line, base, _ in imports(path) if base == "coupled.invariants"]
    assert not importers, f"coupled.invariants is gone; import data_schema.invariants: {importers}"


def test_the_run_loop_never_probes_its_collaborators():
    """Run talks to its material, solver and log through their interfaces only (issue 11):
    no hasattr/getattr on them, no writes into their private state."""
    import ast
    tree = ast.parse((ROOT / "coupled" / "run.py").read_text())
    probes = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
              and isinstance(n.func, ast.Name) and n.func.id in ("hasattr", "getattr")]
    private = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Attribute)
               and n.attr.startswith("_") and not n.attr.startswith("__")
               and not (isinstance(n.value, ast.Name) and n.value.id == "self")]
    assert probes == [] and private == [], (probes, private)


def module_graph() -> dict[str, set[str]]:
    """Project module -> the project modules it imports (anywhere in the file; ``from p
    import m`` of a module m counts as m, of a name as p)."""
    modules = {module_of(p)[0]: p for p in project_files()}

    def owner(dotted: str) -> str | None:   # the module, or the nearest package, of a name
        parts = dotted.split(".")
        while parts and ".".join(parts) not in modules:
            parts.pop()
        return ".".join(parts) or None

    graph = {}
    for name, path in modules.items():
        deps = set()
        for _, base, names in imports(path):
            for n in names or [None]:
                deps.add(f"{base}.{n}" if n and f"{base}.{n}" in modules else owner(base))
        graph[name] = deps - {None, name}
    return graph


def package_of(module: str) -> str:
    return module.split(".")[0]


def test_packages_keep_their_layers():
    layer = {p: i for i, group in enumerate(PACKAGE_LAYERS) for p in group}
    assert set(layer) == set(PACKAGES), "a package missing from PACKAGE_LAYERS"
    upward = sorted(f"{a} imports {b}" for a, deps in module_graph().items() for b in deps
                    if package_of(a) != package_of(b)
                    and layer[package_of(b)] >= layer[package_of(a)])
    assert not upward, f"imports against the layers {PACKAGE_LAYERS}: {upward}"


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index, low, stack, on, groups = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while not group or group[-1] != v:
                group.append(stack.pop())
                on.discard(group[-1])
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return groups


def test_no_module_takes_part_in_an_import_circle():
    graph = module_graph()
    known = [tuple(edge.split(" -> ")) for edge in KNOWN_CIRCLE_IMPORTS_TODO]
    for a, b in known:
        graph[a] = graph.get(a, set()) - {b}
    assert not import_circles(graph), f"import circles: {import_circles(graph)}"
    full = module_graph()
    stale = [f"{a} -> {b}" for a, b in known
             if b not in full.get(a, ()) or not any(a in g and b in g
                                                   for g in import_circles(full))]
    assert not stale, f"no longer closes a circle: take it off KNOWN_CIRCLE_IMPORTS_TODO: {stale}"


def test_no_product_module_is_over_600_lines():
    sizes = {path.relative_to(ROOT).as_posix(): len(path.read_text().splitlines())
             for path in project_files()}
    long = {f"{rel}: {n} lines" for rel, n in sizes.items()
            if n > MAX_LINES and rel not in LONG_MODULES_TODO}
    assert not long, f"modules over {MAX_LINES} lines (split them by job): {sorted(long)}"
    done = [rel for rel in LONG_MODULES_TODO if sizes.get(rel, 0) <= MAX_LINES]
    assert not done, f"no longer over {MAX_LINES} lines: take them off LONG_MODULES_TODO: {done}"


def test_studies_top_level_holds_only_packages_data_folders_and_the_cli():
    """studies/: the command line (cli.py), packages (a folder with Python modules of its
    own) and data folders (scenes, datasets, archives: no Python anywhere inside)."""
    wrong = []
    for entry in sorted((ROOT / "studies").iterdir()):
        if entry.name == "__pycache__":
            continue
        if entry.is_file():
            if entry.name not in STUDIES_TOP_FILES:
                wrong.append(f"{entry.name}: a file (modules go into a package)")
        elif not any(entry.glob("*.py")) and any(entry.rglob("*.py")):
            wrong.append(f"{entry.name}/: a data folder with Python inside")
    assert not wrong, wrong
