"""The package's layers (docs/design.md, "Layers"): no module imports one of a layer above its own, no
two modules import each other (directly or round a longer circle), and an import inside a function
says why it is there.

Read from the source with `ast`, so that every import counts, at the top of a module or inside a function.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ppo_jax", "envs", "experiments")

# Bottom to top; a module may import its own layer's modules and those of the layers below.
LAYERS = (
    "ppo_jax.core",
    "envs",
    "ppo_jax.io",
    "ppo_jax.run",
    "ppo_jax.study",
    "experiments",
    "ppo_jax.cli",
    "ppo_jax",  # the lazy public API (ppo_jax/__init__.py)
)

# The command line defers every import past its argument checks, so that bad input is rejected before
# JAX loads (tests/test_cli.py); its modules need no comment for each one.
DEFERRING_BY_DESIGN = ("ppo_jax.cli",)
REASON = re.compile(r"#.*\b(deferred|optional)\b", re.IGNORECASE)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {
        _module_name(path): path
        for package in PACKAGES
        for path in sorted((ROOT / package).rglob("*.py"))
        if "__pycache__" not in path.parts
    }


MODULES = _modules()


def _layer(module: str) -> int:
    """The index in LAYERS of the longest prefix that names `module` or a package holding it."""
    matches = [prefix for prefix in LAYERS if module == prefix or module.startswith(prefix + ".")]
    return LAYERS.index(max(matches, key=len))


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """The package modules an import statement loads (`from a import b` loads a.b when that is a module)."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        base = node.module or ""
        if node.level:
            anchor = module.split(".") if is_package else module.split(".")[:-1]
            anchor = anchor[: len(anchor) - node.level + 1]
            base = ".".join(anchor + ([base] if base else []))
        names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base for alias in node.names]
    return [name for name in names if name.split(".")[0] in PACKAGES]


def _imports(module: str) -> list[tuple[ast.Import | ast.ImportFrom, str, bool]]:
    """(statement, imported module, at the module's top level) for every package import of `module`."""
    path = MODULES[module]
    tree = ast.parse(path.read_text())
    top = set()
    for statement in tree.body:  # top-level `if`/`try` blocks (TYPE_CHECKING, optional imports) count as top
        if isinstance(statement, ast.If | ast.Try | ast.Import | ast.ImportFrom):
            top.update(id(node) for node in ast.walk(statement))
    return [
        (node, name, id(node) in top)
        for node in ast.walk(tree)
        if isinstance(node, ast.Import | ast.ImportFrom)
        for name in _imported(node, module, path.name == "__init__.py")
    ]


def _target(name: str) -> str:
    """The module of MODULES that an imported name is (or lies in)."""
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


GRAPH = {module: sorted({_target(name) for _, name, _ in _imports(module)} - {module}) for module in MODULES}


def test_the_layers_cover_every_module():
    assert {"ppo_jax.core.train", "envs.registry", "ppo_jax.cli.main"} <= set(MODULES)
    for module in MODULES:
        assert _layer(module) >= 0, module


def test_no_module_imports_a_layer_above_its_own():
    upward = [
        f"{module} ({LAYERS[_layer(module)]}) imports {name} ({LAYERS[_layer(name)]})"
        for module, imported in GRAPH.items()
        for name in imported
        if _layer(name) > _layer(module)
    ]
    assert not upward, "\n".join(upward)


def test_no_circle_of_imports():
    """Tarjan's strongly connected components of the import graph: every one a single module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for name in GRAPH[module]:
            if name not in MODULES:
                continue
            if name not in index:
                visit(name)
                low[module] = min(low[module], low[name])
            elif name in stack:
                low[module] = min(low[module], index[name])
        if low[module] == index[module]:
            component = []
            while True:
                name = stack.pop()
                component.append(name)
                if name == module:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for module in MODULES:
        if module not in index:
            visit(module)
    assert not circles, circles


def _inner_imports(path: Path) -> list[ast.Import | ast.ImportFrom]:
    tree = ast.parse(path.read_text())
    top = set()
    for statement in tree.body:
        if isinstance(statement, ast.If | ast.Try | ast.Import | ast.ImportFrom):
            top.update(id(node) for node in ast.walk(statement))
    return [node for node in ast.walk(tree) if isinstance(node, ast.Import | ast.ImportFrom) and id(node) not in top]


def _has_reason(lines: list[str], node: ast.Import | ast.ImportFrom) -> bool:
    """A `# deferred: ...` or `# optional: ...` comment on the statement, on the imports or comment
    lines just above it (one reason may serve a group of imports), or among the notes of the module's
    section that holds it (the comment lines at the margin below its `# ----` heading)."""
    if any(REASON.search(lines[i]) for i in range(node.lineno - 1, node.end_lineno)):
        return True
    i = node.lineno - 2
    while i >= 0:
        line = lines[i].strip()
        if REASON.search(line):
            return True
        if line and not line.startswith(("#", "import ", "from ", ")")) and not line.endswith(","):
            break
        i -= 1
    while i >= 0 and not lines[i].startswith("# ----"):
        if lines[i].startswith("#") and REASON.search(lines[i]):
            return True
        i -= 1
    return False


def test_an_import_inside_a_function_says_why():
    unexplained = []
    for module, path in MODULES.items():
        if module.startswith(DEFERRING_BY_DESIGN):
            continue
        lines = path.read_text().splitlines()
        unexplained += [
            f"{path.relative_to(ROOT)}:{node.lineno}: {lines[node.lineno - 1].strip()}"
            for node in _inner_imports(path)
            if not _has_reason(lines, node)
        ]
    assert not unexplained, "imports inside functions without a '# deferred: why' or '# optional: ...':\n" + "\n".join(
        unexplained
    )


@pytest.mark.parametrize(
    "module",
    ["envs.registry", "ppo_jax.io.run_folder", "ppo_jax.core.config", "ppo_jax.cli.main", "ppo_jax.cli.train"],
)
def test_what_the_cli_checks_with_imports_no_jax_or_numpy(module):
    """The modules the command line reads before it rejects bad input load neither JAX nor numpy."""
    code = f"import sys, {module}; print(sorted(m for m in ('jax', 'numpy', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
