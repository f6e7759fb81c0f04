"""The house: one name, one place; imports flow one way."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("ocp_crane", "controllers", "studies")
#: Names that several modules define on purpose: a protocol, not a copy.
PROTOCOL_NAMES = {"add_commands"}  # every studies/cli module registers its subcommand with it
#: The layers of ``studies``, top to bottom: a module imports only from its own layer or below.
LAYERS = ("cli", "interop", "report", "analysis", "run", "experiment", "base")


def _modules():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path


def _public_definitions(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            yield node.name
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if isinstance(t, ast.Name):
                    yield t.id


def public_names_defined_twice(paths) -> dict:
    """``{name: [module paths]}`` for public names defined at top level in more than one module."""
    where: dict = {}
    for path in paths:
        for name in set(_public_definitions(path)):
            if name.startswith("_") or name in PROTOCOL_NAMES:
                continue
            where.setdefault(name, []).append(str(path.relative_to(ROOT)))
    return {n: p for n, p in where.items() if len(p) > 1}


def test_every_public_name_is_defined_in_one_module():
    twice = public_names_defined_twice(_modules())
    assert not twice, f"public names defined in several modules: {twice}"


def test_the_meta_test_can_fail(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("def run_study():\n    pass\n_private = 1\n")
    b.write_text("run_study = None\n_private = 2\n")
    global ROOT
    root, ROOT = ROOT, tmp_path
    try:
        assert public_names_defined_twice([a, b]) == {"run_study": ["a.py", "b.py"]}
    finally:
        ROOT = root


def _layer(module: str) -> str:
    parts = module.split(".")
    if parts[0] != "studies":
        return "below"
    return parts[1] if len(parts) >= 2 and parts[1] in LAYERS else "base"


def _imports(path: Path, module: str):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module.rsplit(".", 1)[0] if path.name != "__init__.py" else module
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            yield target
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name


@pytest.mark.parametrize("path", sorted((ROOT / "studies").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT)))
def test_studies_imports_flow_one_way(path):
    rel = path.relative_to(ROOT).with_suffix("")
    module = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
    if module == "studies":  # the package's face re-exports from every layer
        return
    own = LAYERS.index(_layer(module)) if _layer(module) in LAYERS else len(LAYERS)
    for target in _imports(path, module):
        if not target.startswith("studies"):
            continue
        layer = _layer(target)
        if layer in LAYERS and layer != "base":
            assert LAYERS.index(layer) >= own, f"{module} imports {target}: a higher layer ({layer})"
