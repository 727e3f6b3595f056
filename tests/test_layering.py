"""The layering of docs/architecture.md, read from the source (imports parsed, nothing run):

    geometry -> data -> models -> eval -> train -> commands / viewer
                          (viz: pictures, below train)

* geometry depends on torch + kornia (+ the standard library) only;
* data may import geometry (and the shared helpers ``anerf.io`` / ``anerf.progress``), never
  models, eval, train, viz or the command layer;
* models never import data, eval, train or the command layer;
* eval never imports train or the command layer (a run *folder* is loaded above it);
* train never imports the command layer; viz never imports train;
* config never imports models, but for one crossing (:data:`CROSSINGS`): the gan schema reads which
  config sections the generators declare from ``anerf.models.gan.registry`` (so a new generator adds its
  section beside itself, with no edit to config, the command line or the trainer);
* nothing outside the command layer imports it, and nothing imports another module's private
  (``_name``) names -- in the package, the tests, the benchmarks and the tools;
* no import cycle among anerf modules, function-level (lazy) imports included.

Inside models: kernels -> fields / rendering -> nerf_model / gan (fields and rendering never import each
other: the renderer calls a field through a callback); inside data: parsers, meshes and render below the
modules that combine them (collections, scene_data, object_meshes, prepare), and prepare_collection (the run over many
objects) above prepare (one object).

Every layer (a sub-package of ``anerf`` or a top-level module) is named in :data:`RULES`, and every
sub-layer of a layer with sub-packages in :data:`SUB_RULES`, so a new one fails here until its place is
decided.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "anerf"

#: layer -> layers of anerf it must never import ("*": only the ones listed in ALLOWED)
ABOVE_EVAL = {"train", "commands", "viewer", "cli"}
RULES: dict[str, set[str]] = {
    "geometry": {"*"},
    "data": {"models", "eval", "train", "viz", "config"} | ABOVE_EVAL,
    "models": {"data", "eval", "viz"} | ABOVE_EVAL,
    "eval": ABOVE_EVAL,
    "viz": ABOVE_EVAL | {"eval", "data", "models"},
    "train": {"commands", "viewer", "cli"},
    "viewer": {"commands", "cli"},
    "commands": {"cli"},
    # top-level modules
    "config": {"geometry", "data", "models", "eval", "viz"} | ABOVE_EVAL,
    "io": {"geometry", "data", "models", "eval", "viz", "config", "progress"} | ABOVE_EVAL,
    "progress": {"geometry", "data", "models", "eval", "viz", "config", "io"} | ABOVE_EVAL,
    "cli": set(),
    "__init__": {"geometry", "data", "models", "eval", "viz", "config", "io", "progress"} | ABOVE_EVAL,
}
ALLOWED = {"geometry": {"geometry"}}
#: (file, module) imports allowed against RULES. The gan schema asks the model registry which config sections
#: exist: the sections are declared beside their generators, so config depends on the registry of sections
CROSSINGS = {("anerf/config/gan.py", "anerf.models.gan.registry")}


def _layer_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE).parts
    return rel[0] if len(rel) > 1 else rel[0][:-3]


def _absolute(path: Path, node: ast.ImportFrom, root: Path = REPO) -> str:
    """The absolute module of ``from ... import`` (relative imports resolved against ``path`` under ``root``)."""
    if not node.level:
        return node.module or ""
    package = list(path.relative_to(root).with_suffix("").parts)[:-1]  # a module's package, or __init__'s own
    base = package[:len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _anerf_imports(path: Path, root: Path = REPO) -> list[tuple[int, str, list[str]]]:
    """``(line, module, imported names)`` of every absolute ``anerf`` import in ``path`` (also inside
    functions and ``TYPE_CHECKING`` blocks); ``import anerf.x.y`` gives no names."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name, []) for a in node.names if a.name.split(".")[0] == "anerf"]
        elif isinstance(node, ast.ImportFrom):
            module = _absolute(path, node, root)
            if module.split(".")[0] == "anerf":
                found.append((node.lineno, module, [a.name for a in node.names]))
    return found


def _target_layer(module: str, names: list[str]) -> list[str]:
    """The layers an import reaches: ``anerf.train.fit`` -> train; ``from anerf import config`` -> config."""
    parts = module.split(".")
    if len(parts) > 1:
        return [parts[1]]
    return [n for n in names] or ["__init__"]


def _python_files(*folders: str) -> list[Path]:
    return sorted(p for f in folders for p in (REPO / f).rglob("*.py") if ".venv" not in p.parts)


def test_every_layer_has_a_rule():
    layers = {_layer_of(p) for p in PACKAGE.rglob("*.py")}
    assert layers <= set(RULES), f"layers without a rule in tests/test_layering.py: {sorted(layers - set(RULES))}"
    # and the rules name only layers that exist (a renamed layer must not leave a dead rule)
    assert set(RULES) - layers <= {"viewer"}, sorted(set(RULES) - layers)


@pytest.mark.parametrize("layer", sorted(RULES))
def test_layer_imports_only_what_it_may(layer):
    forbidden = RULES[layer]
    bad = []
    for path in PACKAGE.rglob("*.py"):
        if _layer_of(path) != layer:
            continue
        for line, module, names in _anerf_imports(path):
            if (path.relative_to(REPO).as_posix(), module) in CROSSINGS:
                continue
            for target in _target_layer(module, names):
                if target == layer:
                    continue
                if ("*" in forbidden and target not in ALLOWED.get(layer, set())) or target in forbidden:
                    bad.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert not bad, f"anerf.{layer} reaches a layer it must not:\n" + "\n".join(bad)


def test_every_crossing_is_still_made():
    """A crossing of RULES names an import that exists (a removed one must not leave a dead allowance)."""
    made = {(f, m) for f, _ in CROSSINGS for _, m, _ in _anerf_imports(REPO / f)}
    assert CROSSINGS <= made, sorted(CROSSINGS - made)


#: inside a layer with sub-packages: sub-layer (a sub-package or a module directly in the layer) -> the
#: sibling sub-layers it must never import. Every sub-layer of such a layer is named here.
SUB_RULES: dict[str, dict[str, set[str]]] = {
    "models": {
        "kernels": {"fields", "rendering", "gan", "nerf_model"},  # the leaf: numba kernels and their loader
        "fields": {"rendering", "gan", "nerf_model"},  # fields know nothing of rays
        "rendering": {"fields", "gan", "nerf_model"},  # fields reach the renderer through callbacks only
        "nerf_model": {"gan"},  # the fitting model
        "gan": {"nerf_model"},
        "__init__": {"kernels", "fields", "rendering", "gan", "nerf_model"},
    },
    "data": {
        "parsers": {"meshes", "render", "collections", "depth_views", "prepare", "prepare_collection", "scene_data",
                    "object_meshes"},
        "meshes": {"parsers", "render", "collections", "depth_views", "prepare", "prepare_collection", "scene_data",
                   "object_meshes"},
        "render": {"parsers", "collections", "depth_views", "prepare", "prepare_collection", "scene_data",
                   "object_meshes"},
        "collections": {"prepare", "prepare_collection"}, "depth_views": {"prepare", "prepare_collection"},
        "scene_data": {"prepare", "prepare_collection"},
        # the meshes back from a prepared dataset's manifests: reads what prepare wrote, never imports it
        "object_meshes": {"prepare", "prepare_collection", "render"},
        "prepare": {"prepare_collection"},  # one object's dataset knows nothing of the collection run
        "prepare_collection": set(),
        "__init__": {"parsers", "meshes", "render", "collections", "depth_views", "prepare", "prepare_collection",
                     "scene_data", "object_meshes"},
    },
}


def _sub_layer_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE).parts
    return rel[1] if len(rel) > 2 else rel[1][:-3]


def test_every_sub_package_has_rules():
    """A layer that has sub-packages has a rule for each of its sub-layers (and no rule for a gone one)."""
    layered = {p.parent.relative_to(PACKAGE).parts[0] for p in PACKAGE.glob("*/*/__init__.py")}
    assert layered <= set(SUB_RULES), f"layers with sub-packages but no SUB_RULES: {sorted(layered - set(SUB_RULES))}"
    for layer, rules in SUB_RULES.items():
        found = {_sub_layer_of(p) for p in (PACKAGE / layer).rglob("*.py")}
        assert found == set(rules), f"anerf.{layer}: sub-layers {sorted(found)} against rules {sorted(rules)}"


@pytest.mark.parametrize("layer", sorted(SUB_RULES))
def test_sub_layer_imports_only_what_it_may(layer):
    bad = []
    for path in (PACKAGE / layer).rglob("*.py"):
        mine = _sub_layer_of(path)
        forbidden = SUB_RULES[layer][mine]
        for line, module, names in _anerf_imports(path):
            parts = module.split(".")
            if parts[:2] != ["anerf", layer]:
                continue
            targets = [parts[2]] if len(parts) > 2 else names
            bad += [f"{path.relative_to(REPO)}:{line} imports {module}" for t in targets if t != mine and t in forbidden]
    assert not bad, f"a sub-layer of anerf.{layer} reaches a sibling it must not:\n" + "\n".join(bad)


def _module_name(path: Path, root: Path = REPO) -> str:
    """``anerf/eval/features.py`` -> ``anerf.eval.features``; a package's ``__init__.py`` -> the package."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph(package: Path = PACKAGE) -> dict[str, dict[str, int]]:
    """anerf module -> {anerf module it imports: line of the first such import}, read from the source.

    Every ``import`` and ``from ... import`` counts: at module level, inside functions and methods
    (the lazy imports of the commands and the viewer), under ``TYPE_CHECKING``. ``from pkg import
    name`` reaches the module ``pkg.name`` where there is one, else ``pkg`` (its ``__init__``);
    ``import anerf.x.y`` reaches ``anerf.x.y``. The parent packages Python runs first are not edges.
    """
    root = package.parent
    files = {_module_name(p, root): p for p in package.rglob("*.py")}
    graph: dict[str, dict[str, int]] = {}
    for module, path in files.items():
        edges: dict[str, int] = {}
        for line, target, names in _anerf_imports(path, root):
            reached = [f"{target}.{n}" if f"{target}.{n}" in files else target for n in names] or [target]
            for t in reached:
                if t != module and (t not in edges or line < edges[t]):
                    edges[t] = line
        graph[module] = edges
    return graph


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One closed path ``[a, b, ..., a]`` for every group of modules that import each other
    (a strongly connected component of more than one module, Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, {})):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for group in groups:  # the shortest way from the group's first module back to it (breadth first)
        start = min(group)
        parent: dict[str, str] = {}
        queue, last = [start], None
        while last is None:
            v = queue.pop(0)
            for w in sorted(graph[v]):
                if w == start:
                    last = v
                    break
                if w in group and w not in parent:
                    parent[w] = v
                    queue.append(w)
        path = [start]
        while last != start:
            path.insert(1, last)
            last = parent[last]
        cycles.append(path + [start])
    return sorted(cycles)


def _describe_cycle(graph: dict[str, dict[str, int]], cycle: list[str]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:])) + f" -> {cycle[-1]}"


def test_no_import_cycle_among_anerf_modules():
    """No two anerf modules import each other, directly or round a longer loop -- lazy (function-level)
    imports included: a cycle that only works because one side imports late is still a cycle."""
    graph = _import_graph()
    cycles = _cycles(graph)
    assert not cycles, "import cycles among anerf modules:\n" + "\n".join(_describe_cycle(graph, c) for c in cycles)


def test_cycle_check_sees_lazy_and_relative_imports(tmp_path):
    """The graph has function-level and relative imports and ``from package import module`` (the check
    above would pass vacuously otherwise), and every loop is reported."""
    pkg = tmp_path / "anerf"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from anerf.sub.c import C\n")
    (pkg / "a.py").write_text("def f():\n    from anerf import b\n")
    (pkg / "b.py").write_text("from . import a\n")
    (pkg / "sub" / "c.py").write_text("import anerf.sub.d\nC = 1\n")
    (pkg / "sub" / "d.py").write_text("class D:\n    def m(self):\n        from anerf.sub import C\n")
    graph = _import_graph(pkg)
    assert graph["anerf.a"] == {"anerf.b": 2} and graph["anerf.b"] == {"anerf.a": 1}
    assert _cycles(graph) == [["anerf.a", "anerf.b", "anerf.a"], ["anerf.sub", "anerf.sub.c", "anerf.sub.d", "anerf.sub"]]
    assert _describe_cycle(graph, ["anerf.a", "anerf.b", "anerf.a"]) == "anerf.a (line 2) -> anerf.b (line 1) -> anerf.a"


def test_geometry_depends_on_torch_and_kornia_only():
    bad = []
    for path in (PACKAGE / "geometry").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                tops = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                tops = [node.module.split(".")[0]]
            else:
                continue
            bad += [f"{path.relative_to(REPO)}:{node.lineno} {t}" for t in tops
                    if t not in {"torch", "kornia", "anerf"} and t not in sys.stdlib_module_names]
    assert not bad, f"anerf.geometry imports outside torch / kornia / the standard library: {bad}"


def _private_uses(path: Path) -> list[str]:
    """Private names of anerf modules that ``path`` imports or reaches as ``module._name``."""
    tree = ast.parse(path.read_text(), str(path))
    modules: set[str] = set()  # local names bound to anerf modules (or to names imported from them)
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and _absolute(path, node).split(".")[0] == "anerf":
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    bad.append(f"{path.relative_to(REPO)}:{node.lineno} from {_absolute(path, node)} import {a.name}")
                modules.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            modules |= {a.asname or a.name.split(".")[0] for a in node.names if a.name.split(".")[0] == "anerf"}
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            mod = getattr(node, "module", None) or ""
            for part in mod.split("."):
                if part.startswith("_") and not part.startswith("__"):
                    bad.append(f"{path.relative_to(REPO)}:{node.lineno} imports the private module {mod}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            base = node.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id in modules and base.id not in ("self", "cls"):
                bad.append(f"{path.relative_to(REPO)}:{node.lineno} {ast.unparse(node)}")
    return bad


def test_no_module_imports_another_modules_private_names():
    bad = [b for p in _python_files("anerf", "tests", "bench", "tools") for b in _private_uses(p)]
    assert not bad, "private names used outside their module:\n" + "\n".join(bad)


def test_private_name_check_sees_both_forms(tmp_path):
    """The check above finds ``from m import _x`` and ``m._x`` (it would pass vacuously otherwise)."""
    probe = REPO / "tests" / "_layering_probe_tmp.py"
    probe.write_text("from anerf.models.fields.mlp_field import _hidden\nfrom anerf.models.gan import registry\n"
                     "registry._MODELS.pop('x')\nimport anerf.geometry.poses as P\nP._REGISTRY\n")
    try:
        found = _private_uses(probe)
    finally:
        probe.unlink()
    assert len(found) == 3, found


def test_pose_priors_build_by_name_without_importing_data():
    """A saved config names its pose prior ("chairs3d" for 3D Chairs runs); rebuilding it needs
    geometry alone -- no side-effect import of the data layer registers it."""
    code = ("import sys\nfrom anerf.geometry import make_pose_sampler\n"
            "s = make_pose_sampler('chairs3d', radius=2.0)\n"
            "assert s.sample(3).shape == (3, 4, 4)\n"
            "assert not [m for m in sys.modules if m.startswith(('anerf.data', 'anerf.train'))], sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_models_and_eval_load_without_train():
    """Importing every module of models and eval pulls in no trainer and no command."""
    mods = sorted({".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
                   for layer in ("models", "eval") for p in (PACKAGE / layer).rglob("*.py")})
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n    importlib.import_module(m)\n"
            "bad = [m for m in sys.modules if m.startswith(('anerf.train', 'anerf.commands', 'anerf.viewer'))]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
