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
        yield from sorted((ROOT / pkg).rglob("*.py"))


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


def re_exporting_modules(paths) -> list:
    """Modules (not a package's ``__init__``, whose job it is) that define nothing: they only hand on
    names imported from elsewhere."""
    out = []
    for path in paths:
        if path.name == "__init__.py":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        defined = [n for n in _public_definitions(path) if n != "__all__"]
        imports = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        if imports and not defined and not any(isinstance(n, (ast.If, ast.Expr)) and not _is_docstring(n)
                                               for n in tree.body):
            out.append(str(path.relative_to(ROOT)))
    return out


def _is_docstring(node) -> bool:
    return isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)


def test_no_module_only_re_exports_another():
    assert not re_exporting_modules(_modules())


def test_the_re_export_test_can_fail(tmp_path):
    global ROOT
    (tmp_path / "old.py").write_text('"""Moved."""\n\nfrom .new import *  # noqa\nfrom .new import thing\n')
    (tmp_path / "new.py").write_text("thing = 1\n")
    root, ROOT = ROOT, tmp_path
    try:
        assert re_exporting_modules([tmp_path / "old.py", tmp_path / "new.py"]) == ["old.py"]
    finally:
        ROOT = root
