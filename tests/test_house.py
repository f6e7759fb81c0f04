"""The house: one name, one place; imports flow one way."""

import ast
import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("ocp_crane", "controllers", "studies")
#: Names that several modules define on purpose: a protocol, not a copy.
PROTOCOL_NAMES = {"add_commands"}  # every studies/cli module registers its subcommand with it
#: The layers of ``studies``, top to bottom: a module imports only from its own layer or below (the
#: feature folders, tuning and robustness, sit above the layers they use).
LAYERS = ("cli", "interop", "tuning", "robustness", "report", "analysis", "run", "experiment", "base")


@functools.cache
def _parse(text: str) -> ast.Module:
    return ast.parse(text)


def _tree(path: Path) -> ast.Module:
    """The module's syntax tree, parsed once per text in the session (the checks only read it)."""
    return _parse(path.read_text(encoding="utf-8"))


def _modules():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def _public_definitions(path: Path):
    tree = _tree(path)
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
    tree = _tree(path)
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
        tree = _tree(path)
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


# -- one home per concept -------------------------------------------------------------------
#: Concepts whose constants have one home: a name below, given a literal (a module constant, a class
#: attribute or field default, a keyword default), in two places is a second definition.
CONCEPT_CONSTANTS = {
    "validity envelope bounds": ("tip_fraction", "track_margin", "track_min", "track_max"),
    "substep rule": ("ETD_MAX_STEP", "RK4_OMEGA_H", "RK4_MAX_OMEGA_H", "_OMEGA_H", "OMEGA_H"),
}


def _is_literal(node) -> bool:
    if isinstance(node, ast.UnaryOp):
        return _is_literal(node.operand)
    if isinstance(node, (ast.Tuple, ast.List)):
        return all(_is_literal(e) for e in node.elts)
    return isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool)


def _literal_definitions(tree):
    """``(name, line)`` of every name given a literal: module and class assignments, keyword defaults."""
    bodies = [tree.body] + [n.body for n in ast.walk(tree) if isinstance(n, ast.ClassDef)]
    for body in bodies:
        for node in body:
            if isinstance(node, ast.Assign) and _is_literal(node.value):
                yield from ((t.id, node.lineno) for t in node.targets if isinstance(t, ast.Name))
            elif isinstance(node, ast.AnnAssign) and node.value is not None and _is_literal(node.value) \
                    and isinstance(node.target, ast.Name):
                yield node.target.id, node.lineno
    for fn in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
        args = fn.args.args[len(fn.args.args) - len(fn.args.defaults):] + fn.args.kwonlyargs
        defaults = fn.args.defaults + fn.args.kw_defaults
        for arg, default in zip(args, defaults):
            if default is not None and _is_literal(default):
                yield arg.arg, fn.lineno


def _substep_rules(tree):
    """``(function, line)`` of the functions computing a substep count: ``ceil(dt omega / omega_h)``,
    ``ceil(dt / ETD_MAX_STEP)``."""
    for fn in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
        for node in ast.walk(fn):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "ceil":
                names = {getattr(n, "id", getattr(n, "attr", "")) for n in ast.walk(node.args[0]) if
                         isinstance(n, (ast.Name, ast.Attribute))} if node.args else set()
                if any("omega" in n.lower() or "max_frequency" in n or n == "ETD_MAX_STEP" for n in names):
                    yield fn.name, fn.lineno
                    break


def concepts_defined_twice(paths) -> dict:
    """``{concept: [places]}`` for a concept whose constant, or the substep rule itself, has two homes."""
    where: dict = {}
    for path in paths:
        tree = _tree(path)
        rel = str(path.relative_to(ROOT))
        for name, line in _literal_definitions(tree):
            for concept, names in CONCEPT_CONSTANTS.items():
                if name in names:
                    where.setdefault((concept, name), []).append(f"{rel}:{line}")
        for name, line in _substep_rules(tree):
            where.setdefault(("substep rule", "ceil(dt omega_max / omega_h)"), []).append(f"{rel}:{line} {name}")
    return {f"{c}: {n}": p for (c, n), p in where.items() if len(p) > 1}


def test_every_concept_constant_has_one_home():
    twice = concepts_defined_twice(_modules())
    assert not twice, f"a concept defined in two places: {twice}"


def test_the_concept_test_can_fail(tmp_path):
    global ROOT
    (tmp_path / "a.py").write_text("from dataclasses import dataclass\n\n@dataclass\nclass Limits:\n"
                                   "    tip_fraction: float = 0.2\n\n"
                                   "def plant(dt, w):\n    return math.ceil(dt * w.max_frequency / 1.0)\n")
    (tmp_path / "b.py").write_text("class Envelope:\n    tip_fraction = 0.3\n\n"
                                   "def cache(dt, omega, omega_h=1.0):\n    return math.ceil(dt * omega / omega_h)\n")
    (tmp_path / "c.py").write_text("def run(tip_fraction=0.2):\n    pass\n")
    root, ROOT = ROOT, tmp_path
    try:
        twice = concepts_defined_twice([tmp_path / "a.py", tmp_path / "b.py"])
        assert set(twice) == {"validity envelope bounds: tip_fraction", "substep rule: ceil(dt omega_max / omega_h)"}
        assert concepts_defined_twice([tmp_path / "b.py", tmp_path / "c.py"]) == {
            "validity envelope bounds: tip_fraction": ["b.py:2", "c.py:1"]}
    finally:
        ROOT = root


# -- ocp_crane's private names stay inside it -------------------------------------------------
def _private_methods_of(package: str) -> set:
    """Names of the private methods (``_x``, not dunders) defined in ``package``'s classes."""
    out = set()
    for path in (ROOT / package).rglob("*.py"):
        for cls in (n for n in ast.walk(_tree(path)) if isinstance(n, ast.ClassDef)):
            out |= {f.name for f in cls.body if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                    and _private(f.name)}
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_reads(paths, package: str = "ocp_crane") -> list:
    """Places outside ``package`` that read a private name of it: a private module, an imported private
    name, a private attribute of an imported module, a private method only ``package`` defines."""
    inside = set(_private_methods_of(package))
    for path in paths:
        for cls in (n for n in ast.walk(_tree(path)) if isinstance(n, ast.ClassDef)):
            inside -= {f.name for f in cls.body if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))}
    out = []
    for path in paths:
        tree = _tree(path)
        rel = str(path.relative_to(ROOT))
        bound = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] == package:
                parts = node.module.split(".")
                for alias in node.names:
                    if any(_private(p) for p in parts) or _private(alias.name):
                        out.append(f"{rel}:{node.lineno}: from {node.module} import {alias.name}")
                    bound.add(alias.asname or alias.name)
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == package:
                        if any(_private(p) for p in alias.name.split(".")):
                            out.append(f"{rel}:{node.lineno}: import {alias.name}")
                        bound.add((alias.asname or alias.name).split(".")[0])
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and _private(node.attr):
                if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                    continue  # an object's own attribute
                if isinstance(node.value, ast.Name) and node.value.id in bound:
                    out.append(f"{rel}:{node.lineno}: {node.value.id}.{node.attr}")
                elif node.attr in inside:
                    out.append(f"{rel}:{node.lineno}: .{node.attr} (private to {package})")
    return sorted(out, key=lambda s: (s.split(":")[0], int(s.split(":")[1])))


def test_no_module_outside_ocp_crane_reads_its_private_names():
    outside = [p for pkg in ("controllers", "studies") for p in sorted((ROOT / pkg).rglob("*.py"))]
    assert not private_reads(outside)


def test_the_private_name_test_can_fail(tmp_path):
    global ROOT
    (tmp_path / "ocp_crane").mkdir()
    (tmp_path / "ocp_crane" / "plant.py").write_text("class Plant:\n    def _etd_coefficients(self):\n        pass\n")
    user = tmp_path / "user.py"
    user.write_text("from ocp_crane import _checks\nfrom ocp_crane.checks import real\nimport ocp_crane\n\n"
                    "ocp_crane._cache.x\nreal._hidden\nplant._etd_coefficients(p)\nocp_crane.__version__\n")
    root, ROOT = ROOT, tmp_path
    try:
        assert private_reads([user]) == ["user.py:1: from ocp_crane import _checks", "user.py:5: ocp_crane._cache",
                                         "user.py:6: real._hidden", "user.py:7: ._etd_coefficients (private to ocp_crane)"]
    finally:
        ROOT = root


# -- a feature folder reaches the layers through their faces -----------------------------------
FEATURES = ("tuning", "robustness")
#: The layers' faces (a module at the base, ``studies.metrics``, is its own face).
FACED = ("cli", "interop", "report", "analysis", "run", "experiment")


def reached_around_a_face(paths) -> list:
    """``module -> target`` where a feature folder's module imports a layer's module, not its face."""
    out = []
    for path in paths:
        rel = path.relative_to(ROOT).with_suffix("")
        module = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        for target in _imports(path, module):
            parts = target.split(".")
            if parts[0] == "studies" and len(parts) > 2 and parts[1] in FACED:
                out.append(f"{module} -> {target}")
    return out


def test_feature_folders_reach_the_layers_through_their_faces():
    paths = [p for f in FEATURES for p in sorted((ROOT / "studies" / f).glob("*.py"))]
    assert len(paths) >= 7 and not reached_around_a_face(paths)


def test_the_face_test_can_fail(tmp_path):
    global ROOT
    (tmp_path / "studies" / "tuning").mkdir(parents=True)
    bad = tmp_path / "studies" / "tuning" / "trials.py"
    bad.write_text("from ..run.pipeline import execute_campaign\nfrom ..run import closed_loop\nfrom ..metrics import METRICS\n")
    root, ROOT = ROOT, tmp_path
    try:
        assert reached_around_a_face([bad]) == ["studies.tuning.trials -> studies.run.pipeline"]
    finally:
        ROOT = root
