"""The library's layout: subpackages in layers whose imports run one way, no import cycle between
modules (inside a subpackage too), and nothing under mjcomm/ imports the recipes of train/ or
eval/."""

import ast

import pytest

from .conftest import REPO

LAYERS = ("physics", "core", "game", "evaluation", "training", "methods", "zs", "viz", "cli")
"""mjcomm's subpackages, lowest first: a module may import its own subpackage and the ones below
it, never one above (README.md, "Layout")."""


def _modules() -> dict[str, object]:
    """{dotted name below mjcomm (``game.rules``; a package's __init__ is ``game``): its path}."""
    root = REPO / "mjcomm"
    out = {}
    for path in root.rglob("*.py"):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts) or "__init__"] = path
    return out


def _imports() -> dict[str, set[str]]:
    """{module: the mjcomm modules it imports}, at module level and inside functions alike. An
    import of ``mjcomm.pkg.mod`` (or ``from mjcomm.pkg import mod``) is an edge to that module,
    one of ``mjcomm.pkg`` to the package's __init__."""
    modules = _modules()

    def resolve(dotted: str) -> str | None:
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "mjcomm":
                base = node.module.partition(".")[2]
                for alias in node.names:
                    full = f"{base}.{alias.name}" if base else alias.name
                    target = full if full in modules else resolve(base)
                    if target:
                        deps.add(target)
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("mjcomm."):
                        target = resolve(alias.name.partition(".")[2])
                        if target:
                            deps.add(target)
        graph[name] = deps - {name}
    return graph


def _layer(module: str) -> str:
    return module.split(".")[0]


def test_every_module_sits_in_a_layer():
    stray = [m for m in _modules() if _layer(m) not in (*LAYERS, "__init__", "__main__")]
    assert not stray, f"modules outside the layers {LAYERS}: {stray}"


def test_imports_run_down_the_layers():
    graph = _imports()
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    upward = [
        f"{m} -> {d}"
        for m, deps in graph.items()
        if _layer(m) in rank
        for d in deps
        if _layer(d) in rank and rank[_layer(d)] > rank[_layer(m)]
    ]
    assert not upward, "imports against the layer order: " + ", ".join(sorted(upward))
    # the physics imports nothing else of mjcomm
    assert all(_layer(d) == "physics" for m in graph if _layer(m) == "physics" for d in graph[m])


def test_the_library_imports_without_a_cycle():
    graph = _imports()
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> None:
        for dep in sorted(graph.get(module, ())):
            assert dep not in path, "import cycle: " + " -> ".join([*path, dep])
            if dep not in done:
                visit(dep, [*path, dep])
        done.add(module)

    for module in sorted(graph):
        visit(module, [module])
    assert "physics.jaxprs" in graph["physics.linalg"]
    assert "physics.linalg" not in graph["physics.batchlast"]


def test_the_checks_see_a_cycle_inside_a_subpackage_and_an_upward_import(monkeypatch):
    """The checks above fail on a hand-built graph with a cycle inside `methods` and an import
    of the benchmark from the rules."""
    fake = {"methods": {"methods.gradient"}, "methods.gradient": {"methods"}, "game.rules": set()}
    monkeypatch.setattr(__import__(__name__, fromlist=["_imports"]), "_imports", lambda: fake)
    with pytest.raises(AssertionError, match="import cycle: methods -> methods.gradient"):
        test_the_library_imports_without_a_cycle()
    fake = {"game.rules": {"zs.benchmark"}, "zs.benchmark": set(), "physics.linalg": set()}
    with pytest.raises(AssertionError, match="game.rules -> zs.benchmark"):
        test_imports_run_down_the_layers()


def test_the_library_does_not_import_its_recipes():
    for path in (REPO / "mjcomm").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n.split(".")[0] in ("train", "eval") for n in names), path.name


MAX_FUNCTION_LINES = 60
"""The longest function body, in lines, its docstring aside (issue: "no function over about
60, unless a comment says why")."""


def _long_functions(source: str) -> list[tuple[str, int]]:
    """(name, body lines less the docstring) of every function in ``source`` over
    `MAX_FUNCTION_LINES` without a ``# long: REASON`` comment between its ``def`` and the
    third line of its body."""
    lines = source.splitlines()
    out = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        first = node.body[0]
        has_doc = isinstance(first, ast.Expr) and isinstance(
            getattr(first, "value", None), ast.Constant
        )
        body_start = node.body[1].lineno if has_doc and len(node.body) > 1 else first.lineno
        length = node.end_lineno - body_start + 1
        if has_doc and len(node.body) == 1:
            length = 0
        head = lines[node.lineno - 1 : body_start + 2]
        reason = any(line.strip().startswith("# long: ") for line in head)
        if length > MAX_FUNCTION_LINES and not reason:
            out.append((node.name, length))
    return out


def test_no_function_is_long_unless_a_comment_says_why():
    long = {
        str(path.relative_to(REPO)): found
        for path in (REPO / "mjcomm").rglob("*.py")
        if (found := _long_functions(path.read_text()))
    }
    assert not long, long


def test_the_length_check_counts_the_body_and_reads_the_reason():
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES + 1))
    doc = '    """A docstring\n    of two lines."""\n'
    assert _long_functions("def f():\n" + doc + body) == [("f", MAX_FUNCTION_LINES + 1)]
    assert _long_functions("def f():\n" + doc + body[body.index("\n") + 1 :]) == []
    why = "    # long: one table of rows, read top to bottom\n"
    assert _long_functions("def f():\n" + doc + why + body) == []
