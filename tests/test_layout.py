"""The library's layout: its modules import one another without a cycle, and nothing under
mjcomm/ imports the recipes of train/ or eval/."""

import ast

from .conftest import REPO


def _imports() -> dict[str, set[str]]:
    """{module: the mjcomm modules it imports}, at module level and inside functions alike; a
    subpackage (mjcomm/methods/) is one module made of its files."""
    root = REPO / "mjcomm"
    files: dict[str, list] = {}
    for p in root.rglob("*.py"):
        files.setdefault(p.stem if p.parent == root else p.parent.name, []).append(p)
    modules = set(files)
    graph = {}
    for name, paths in files.items():
        deps = set()
        nodes = [n for path in paths for n in ast.walk(ast.parse(path.read_text()))]
        for node in nodes:
            if isinstance(node, ast.ImportFrom) and node.module == "mjcomm":
                deps |= {a.name for a in node.names if a.name in modules}
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mjcomm."):
                deps.add(node.module.split(".")[1])
            elif isinstance(node, ast.Import):
                deps |= {a.name.split(".")[1] for a in node.names if a.name.startswith("mjcomm.")}
        graph[name] = deps - {name, "__init__", "__main__"}
    return graph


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
    assert "jaxprs" in graph["linalg"] and "linalg" not in graph["batchlast"]
    # the rules and the physics know nothing of methods, pools or the benchmark
    for low in ("arm", "game", "envs", "agents", "population"):
        assert not graph[low] & {"methods", "pool", "benchmark", "cli"}, low


def test_the_library_does_not_import_its_recipes():
    for path in (REPO / "mjcomm").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n.split(".")[0] in ("train", "eval") for n in names), path.name
