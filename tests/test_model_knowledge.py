"""What a model is, only its registry says: no module outside ``anerf/models/gan/registry.py`` and the config
loader compares a model's name (``config.model == "gan2d"``, ``model in ("anerf", ...)``); they ask the
model's :class:`~anerf.models.gan.registry.ModelSpec` (``posed``, ``has_opacity``, ``has_depth``,
``view_dependent_field``, ``normalize``, ``config_section``). Read from the source, nothing run."""

from __future__ import annotations

import ast
from pathlib import Path

from anerf.config.loader import MODEL_ALIASES
from anerf.models.gan import registry

REPO = Path(__file__).resolve().parents[1]
#: the modules that may name models: the registry, and the loader that resolves their old names
OWNERS = {"anerf/models/gan/registry.py", "anerf/config/loader.py"}
#: names a comparison gives away as a model's ("mlp" aside: FieldConfig.kind says "mlp" too)
MODEL_NAMES = (set(registry.available_models()) | set(MODEL_ALIASES)) - {"mlp"}


def _names_a_model(node: ast.AST) -> bool:
    """``x.model`` / ``model`` / ``model_name``: an expression that holds a model's name."""
    if isinstance(node, ast.Attribute):
        return node.attr in ("model", "model_name")
    return isinstance(node, ast.Name) and node.id in ("model", "model_name")


def _strings(node: ast.AST) -> set[str]:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return {node.value}
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return {s for e in node.elts for s in _strings(e)}
    return set()


def model_name_tests(path: Path, root: Path = REPO) -> list[str]:
    """``path:line`` (relative to ``root``) of every comparison of a model's name with a literal in ``path``."""
    bad = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if not isinstance(node, ast.Compare):
            continue
        operands = [node.left, *node.comparators]
        literals = set().union(*(_strings(o) for o in operands))
        if (literals and any(_names_a_model(o) for o in operands)) or literals & MODEL_NAMES:
            bad.append(f"{path.relative_to(root)}:{node.lineno} {ast.unparse(node)}")
    return bad


def test_no_module_outside_the_registry_compares_model_names():
    files = sorted(p for p in (REPO / "anerf").rglob("*.py") if p.relative_to(REPO).as_posix() not in OWNERS)
    bad = [b for p in files for b in model_name_tests(p)]
    assert not bad, "model names compared outside the registry (ask registry.model_spec(name) instead):\n" + "\n".join(bad)


def test_the_check_sees_each_form(tmp_path):
    """The check finds ``config.model == "..."``, ``model in (...)`` and a bare model name (it would pass vacuously
    otherwise), and leaves ``field.kind == "mlp"`` alone."""
    probe = tmp_path / "probe.py"
    probe.write_text('if config.model == "gan2d": pass\nif model in ("x", "y"): pass\nif name != "hologan": pass\n'
                     'if f.kind == "mlp": pass\n')
    found = [b.split(" ", 1)[0] for b in model_name_tests(probe, root=tmp_path)]
    assert found == ["probe.py:1", "probe.py:2", "probe.py:3"], found


def test_capabilities_of_the_built_in_models():
    spec = registry.model_spec
    assert [m for m in registry.available_models() if not spec(m).posed] == ["gan2d"]
    assert {m for m in registry.available_models() if not spec(m).has_depth} == {"gan2d", "hologan"}
    assert {m for m in registry.available_models() if not spec(m).has_opacity} == {"gan2d", "hologan"}
    assert [m for m in registry.available_models() if spec(m).view_dependent_field] == ["mlp"]
    assert {k: c.__name__ for k, c in registry.config_sections().items()} == {
        "triplane": "TriplaneConfig", "platonic": "PlatonicConfig", "hologan": "HologanConfig"}
