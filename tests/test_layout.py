"""The package's layer map (docs/architecture.md "The map"): each module imports only from its
own layer and the layers below it, lazy imports included, so there is no import cycle;
no module uses another package's private name; the top level holds at most six modules
and no module is over 400 lines."""
from __future__ import annotations

import ast
from pathlib import Path


PACKAGE = Path(__file__).resolve().parent.parent / "jcount"

# bottom to top; a module belongs to the first layer with a prefix of its name
LAYERS = [
    ("base", ("jcount", "jcount.io", "jcount.platform", "jcount.reference")),
    ("scene", ("jcount.scene",)),
    ("skills", ("jcount.scene.skills",)),
    ("config", ("jcount.config", "jcount.studies")),       # the studies' files, read
    ("model", ("jcount.model",)),
    ("run folder", ("jcount.runfolder",)),
    ("engine", ("jcount.engine",)),
    ("findings", ("jcount.findings",)),
    ("studies", ("jcount.studies.run", "jcount.studies.search", "jcount.studies.paper")),
    ("beyond", ("jcount.beyond",)),
    ("sweeps", ("jcount.sweep",)),
    ("multiverse", ("jcount.multiverse",)),
    ("cluster", ("jcount.cluster",)),
    ("bench", ("jcount.bench",)),
    ("cli", ("jcount.cli",)),
]


def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _layer(module: str) -> int:
    best, rank = -1, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, rank = len(p), i
    assert rank >= 0, f"{module} is in no layer"
    return rank


def _imports(path: Path, modules) -> set[str]:
    """The jcount modules ``path`` imports, wherever in it (a lazy import too)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        out |= {n for n in names if n in modules}
    return out


def test_each_module_imports_only_its_layer_and_below():
    modules = _modules()
    wrong = []
    for name, path in modules.items():
        for dep in _imports(path, modules) - {name}:
            if _layer(dep) > _layer(name):
                wrong.append(f"{name} ({LAYERS[_layer(name)][0]}) imports {dep} "
                             f"({LAYERS[_layer(dep)][0]})")
    assert not wrong, "\n".join(wrong)


def test_no_two_folders_import_each_other():
    """Folders are layers too: where a module of folder A imports one of folder B, no
    module of B imports one of A (the top level's modules, the base and the command
    line, are not a folder)."""
    modules = _modules()
    folder = lambda m: (modules[m].parent.name if modules[m].parent != PACKAGE else None)
    uses = {}
    for name, path in modules.items():
        for dep in _imports(path, modules):
            a, b = folder(name), folder(dep)
            if a and b and a != b:
                uses.setdefault((a, b), f"{name} imports {dep}")
    both = [f"{uses[(a, b)]}; {uses[(b, a)]}" for a, b in uses if a < b and (b, a) in uses]
    assert not both, "\n".join(both)


def test_the_docs_map_names_every_module():
    """docs/architecture.md's map names each module in its folder's row (a package's
    ``__init__.py`` by its folder), so the map is the tree."""
    doc = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    rows = [r.split("|")[2] for r in doc[doc.index("## The map"):doc.index("## The run")]
            .splitlines() if r.startswith("| ") and r.count("|") >= 4]
    missing = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        folder = rel.parent.as_posix()
        if folder == ".":
            named = any(f"`{rel.name}`" in r for r in rows)
        elif rel.name == "__init__.py":
            named = any(f"`{folder}/" in r or f"{folder.split('/')[-1]}/" in r for r in rows)
        else:
            top = folder.split("/")[0]
            named = any(f"`{folder}/{rel.name}`" in r or (
                f"`{top}/" in r and f"`{rel.name}`" in r) for r in rows)
        if not named:
            missing.append(rel.as_posix())
    assert not missing, f"docs/architecture.md's map names none of {missing}"


def test_no_private_name_is_used_across_packages():
    """``from jcount.x import _name`` and ``x._name`` on an imported jcount module, from
    another package."""
    modules = _modules()
    package = lambda m: m.rsplit(".", 1)[0] if modules[m].name != "__init__.py" else m
    wrong = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module in modules:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    if full in modules:
                        aliases[a.asname or a.name] = full
                    elif a.name.startswith("_") and package(node.module) != package(name):
                        wrong.append(f"{name}: from {node.module} import {a.name}")
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__")
                    and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and package(aliases[node.value.id]) != package(name)):
                wrong.append(f"{name}: {node.value.id}.{node.attr}")
    assert not wrong, "\n".join(sorted(set(wrong)))


def test_the_top_level_is_small_and_no_module_is_long():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= 6, top
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 400}
    assert not long, long


def test_no_test_module_imports_another():
    """What the test modules share is in ``tests/helpers.py`` and ``conftest.py``; none
    imports another test module, lazy imports included."""
    tests = Path(__file__).resolve().parent
    names = {p.stem for p in tests.glob("test_*.py")}
    found = []
    for path in sorted(tests.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module in names:
                found.append(f"{path.name}: from {node.module}")
            elif isinstance(node, ast.Import):
                found += [f"{path.name}: import {a.name}" for a in node.names
                          if a.name in names]
    assert not found, found


# What the docs name that no checkout holds: the outputs their commands write (git
# ignores them) and a placeholder
DOC_OUTPUTS = {"results/paper", "results/study2-quick/", "results/evidence/NAME.json",
               "results/study"}


def test_every_path_the_docs_name_exists():
    """Each repository path in backquotes in the README, docs/ and results/README.md is
    in the tree (a moved module or a removed file shows here), but the outputs their
    commands write."""
    import re
    root = PACKAGE.parent
    pattern = re.compile(r"`((?:jcount|experiments|sweeps|tests|notebooks|docs|results)/"
                         r"[A-Za-z0-9_./{},*-]+)")

    def expand(path):                       # study{1,2,3}.toml: each of the three
        m = re.search(r"\{([^}]*)\}", path)
        if not m:
            return [path]
        return [q for alt in m.group(1).split(",")
                for q in expand(path[:m.start()] + alt + path[m.end():])]

    def exists(path):
        return any(list(where.glob(path)) if "*" in path else (where / path).exists()
                   for where in (root, root / "results"))

    missing = []
    for doc in ("README.md", "docs/architecture.md", "docs/decisions.md",
                "results/README.md", "pyproject.toml"):
        for m in pattern.finditer((root / doc).read_text()):
            for path in expand(m.group(1).rstrip(".,")):
                if path not in DOC_OUTPUTS and not exists(path):
                    missing.append(f"{doc}: {path}")
    assert not missing, missing
