"""The package reads one way: core -> scene -> accel -> render -> cache -> pipeline -> cluster ->
measure -> cli. A module imports only from its own stage or an earlier one, and no group of
modules imports itself round in a cycle (imports inside functions count too)."""
import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "clcache"
STAGES = ["core", "scene", "accel", "render", "cache", "pipeline", "cluster", "measure", "cli"]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """The clcache modules ``path`` imports, resolved to existing modules."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            if node.level:
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # "from . import x" may name a module x or a name in the package
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            if t.split(".")[0] == "clcache" and t in MODULES:
                found.add(t)
    found.discard(name)
    return found


MODULES = {module_name(p): p for p in PKG.rglob("*.py")}


def stage(module: str) -> int | None:
    parts = module.split(".")
    return STAGES.index(parts[1]) if len(parts) > 1 and parts[1] in STAGES else None


def graph() -> dict[str, set[str]]:
    return {m: imports(p) for m, p in MODULES.items()}


def test_every_module_belongs_to_a_stage():
    loose = [m for m in MODULES if m != "clcache" and stage(m) is None]
    assert not loose, f"modules outside the stage packages: {loose}"


def test_no_module_imports_from_a_later_stage():
    backward = [(m, t) for m, ts in graph().items() if m != "clcache"
                for t in ts if stage(t) > stage(m)]
    assert not backward, "backward imports: " + ", ".join(f"{m} -> {t}" for m, t in backward)


def test_no_import_cycle():
    g = graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m, path):
        state[m] = 1
        for t in sorted(g[m]):
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(t):] + [t]))
            if t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [m])


def test_the_checker_sees_a_backward_import(tmp_path):
    """The parser resolves relative imports (so the tests above can fail)."""
    assert "clcache.render.integrator" in imports(PKG / "pipeline.py")
    assert "clcache.core.device" in imports(PKG / "render" / "device_scene.py")
    assert stage("clcache.cli.render") > stage("clcache.measure.sweep") > stage("clcache.core")
