"""The package's layout: every import resolves, no cycles, no private names across modules,
modules of a readable size. Static (the source's syntax trees): nothing is compiled."""

import ast
import importlib
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent / "jaxtrack"
MAX_LINES = 600
# modules still over MAX_LINES, and why: each entry must still be over (the list shrinks)
TOO_LONG = {}
# private names a module takes from another: none
PRIVATE_IMPORTS = {}


def _modules():
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent)
        parts = rel.with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = (path, ast.parse(path.read_text()))
    return out


MODULES = _modules()


def _package(name, path):
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _relative_imports(name, path, tree, top_level_only=False):
    """(target module, imported names, line) of each relative import."""
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.level:
            base = _package(name, path).split(".")
            base = base[:len(base) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
            yield target, [a.name for a in node.names], node.lineno


def test_every_relative_import_resolves_to_a_module_and_its_names():
    """A module moved into a subpackage keeps working where its imports are lazy (inside
    functions), which no import-time check sees."""
    missing = []
    for name, (path, tree) in MODULES.items():
        for target, names, line in _relative_imports(name, path, tree):
            if target not in MODULES:
                missing.append(f"{path.name}:{line}: no module {target}")
                continue
            mod = importlib.import_module(target)
            for n in names:
                if not hasattr(mod, n) and f"{target}.{n}" not in MODULES:
                    missing.append(f"{path.name}:{line}: {target} has no {n}")
    assert not missing, "\n".join(missing)


def test_no_private_name_is_imported_across_modules():
    found = {}
    for name, (path, tree) in MODULES.items():
        for target, names, _line in _relative_imports(name, path, tree):
            for n in names:
                # a private module's own names are the package's internals, not a
                # module's private names; a private module imported whole is listed
                private = (n.startswith("_") and not n.startswith("__")
                           and f"{target}.{n}" not in MODULES)
                if private:
                    found.setdefault(str(path.relative_to(ROOT.parent)), []).append(
                        f"{target}.{n}")
    assert {k: sorted(v) for k, v in found.items()} == PRIVATE_IMPORTS


def test_no_import_cycle_at_import_time():
    """Module-level imports only: those inside functions run when called."""
    graph = {name: {t for t, _, _ in _relative_imports(name, path, tree, top_level_only=True)
                    if t != name}
             for name, (path, tree) in MODULES.items()}
    state = {}

    def visit(n, stack):
        state[n] = "open"
        for m in graph.get(n, ()):
            if state.get(m) == "open":
                raise AssertionError("import cycle: " + " -> ".join(stack + [n, m]))
            if m not in state:
                visit(m, stack + [n])
        state[n] = "done"

    for n in graph:
        if n not in state:
            visit(n, [])


def test_modules_stay_readable_in_size():
    sizes = {str(path.relative_to(ROOT.parent)): len(path.read_text().splitlines())
             for path, _ in MODULES.values()}
    over = {p for p, n in sizes.items() if n > MAX_LINES}
    assert over == set(TOO_LONG), {p: sizes[p] for p in over ^ set(TOO_LONG)}
