"""The layering of DESIGN.md: geometry depends on torch + kornia only; data never imports models."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "anerf"


def _imports(folder: Path) -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name, set()).add(str(path.relative_to(PACKAGE)))
    return found


def test_geometry_depends_on_torch_and_kornia_only():
    allowed_third_party = {"torch", "kornia"}
    bad = {}
    for name, where in _imports(PACKAGE / "geometry").items():
        top = name.split(".")[0]
        if name.startswith("anerf.") and not name.startswith("anerf.geometry"):
            bad[name] = where
        elif top not in allowed_third_party and top != "anerf" and top not in sys.stdlib_module_names:
            bad[name] = where
    assert not bad, f"anerf.geometry imports outside torch/kornia/stdlib: {bad}"


def test_data_never_imports_models():
    bad = {n: w for n, w in _imports(PACKAGE / "data").items() if n.startswith("anerf.models")}
    assert not bad, bad
