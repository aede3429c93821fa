"""The package's shape: layers, no import circles, short units, one source for each option."""
import ast
import pathlib

import pytest

from conftest import REPO

PACKAGE = REPO / "meshlab_arap_sphere"
TOP = "meshlab_arap_sphere"
#: layer of each part of the package; a module may import only from its own layer or below
LAYERS = {"errors": 0, "options": 0, "presets": 0, "core": 1, "mesh": 2, "meshlab": 3,
          "apps": 4, "cli": 5, "__main__": 6}


def _module_name(path):
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules():
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _imports(name, path, modules):
    """Package modules ``name`` imports (at top level or in a function)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        targets = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
        for target in targets:
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target not in (name, TOP):
                found.add(target)
    return found


def _graph():
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _layer(name):
    if name == TOP:
        return None                       # the lazy facade (imports only inside __getattr__)
    return LAYERS[name.split(".")[1]]


def test_every_module_has_a_layer():
    for name in _modules():
        if name != TOP:
            assert name.split(".")[1] in LAYERS, f"{name} is in no layer"


def test_no_module_imports_from_a_layer_above():
    upward = [f"{a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})"
              for a, targets in _graph().items() if a != TOP
              for b in targets if _layer(b) > _layer(a)]
    assert not upward, "\n".join(upward)


def test_no_import_circles():
    graph = _graph()
    state, stack, circles = {}, [], []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for target in sorted(graph[node]):
            if state.get(target) == "open":
                circles.append(stack[stack.index(target):] + [target])
            elif target not in state:
                visit(target)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node)
    assert not circles, "\n".join(" -> ".join(c) for c in circles)


def test_nothing_imports_the_command_line():
    importers = [a for a, targets in _graph().items() if any(t.startswith(f"{TOP}.cli") for t in targets)
                 and not a.startswith(f"{TOP}.cli") and a != f"{TOP}.__main__"]
    assert not importers


def test_the_core_reads_no_files_and_knows_no_pymeshlab():
    for name, path in _modules().items():
        if not name.startswith(f"{TOP}.core"):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                assert not any(a.name.startswith("pymeshlab") for a in node.names), name
            elif isinstance(node, ast.ImportFrom):
                assert not (node.module or "").startswith("pymeshlab"), name
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id != "open", f"{name} opens a file"


def test_units_are_short():
    long_functions, long_modules = [], []
    for name, path in _modules().items():
        text = path.read_text(encoding="utf-8")
        if len(text.splitlines()) > 520:
            long_modules.append(f"{name}: {len(text.splitlines())} lines")
        limit = 85 if name.startswith(f"{TOP}.core") else 100
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > limit:
                    long_functions.append(f"{name}.{node.name}: {length} lines (limit {limit})")
    assert not long_modules and not long_functions, "\n".join(long_modules + long_functions)


# --------------------------------------------------------------------------
# one source for each option


def test_options_defaults_reach_the_api_plugin_and_command_line():
    from meshlab_arap_sphere.cli.common import given_options
    from meshlab_arap_sphere.cli.main import build_parser
    from meshlab_arap_sphere.meshlab.meshset import MeshSet  # noqa: F401  (registers the filters)
    from meshlab_arap_sphere.meshlab.filters import FILTERS
    from meshlab_arap_sphere.options import CleaningOptions, MappingOptions

    defaults = MappingOptions().as_dict()
    # the API: no default of its own (parametrize takes the options object)
    from meshlab_arap_sphere.core.parametrize import parametrize
    assert MappingOptions.merged() == MappingOptions()
    assert "init" not in parametrize.__code__.co_varnames[:parametrize.__code__.co_argcount]
    # the plugin: every mapping option it shows has the options object's default
    generate = {p.name: p.default for p in FILTERS["generate_spherical_parametrization_arap"].params}
    for name, value in defaults.items():
        if name in generate:
            assert generate[name] == value, name
    clean = {p.name: p.default for p in FILTERS["meshing_clean_for_spherical_parametrization"].params}
    assert clean == CleaningOptions().as_dict()
    # the command line: no flag given, no option passed, so the object's defaults apply
    for command in (["run", "in.obj", "-o", "out.ply"], ["batch", "in", "-o", "out"]):
        args = build_parser().parse_args(command)
        assert given_options(args, MappingOptions) == {}
    # and every flag's help shows the same default
    run = next(a for a in build_parser()._subparsers._group_actions[0].choices["run"]._actions
               if "--max-iterations" in a.option_strings)
    assert f"(default: {defaults['max_iterations']})" in run.help


def test_option_limits_are_checked_once_for_all_entry_points():
    from meshlab_arap_sphere.options import MappingOptions

    for bad in ({"similarity": 1.0}, {"max_iterations": 0}, {"polish_area_weight": 0.0},
                {"init": "spectral"}, {"tolerance": float("nan")},
                {"polish": "yes"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MappingOptions(**bad)
    with pytest.raises(ValueError, match="unknown option 'radius'"):
        MappingOptions.merged(radius=2.0)
    from meshlab_arap_sphere.cli.main import build_parser
    for flags in (["--similarity", "1"], ["--max-iterations", "0"], ["--polish-area-weight", "0"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["run", "in.obj", "-o", "out.ply", *flags])


def test_presets_have_one_copy(tmp_path):
    """The presets are the top-level filters/ folder (setup.py installs it as package data)."""
    from meshlab_arap_sphere.presets import PRESET_DIR, PRESETS

    assert sorted(p.name for p in (REPO / "filters").glob("*.mlx")) == sorted(PRESETS)
    shipped = sorted(p.name for p in pathlib.Path(PRESET_DIR).glob("*.mlx"))
    assert shipped == sorted(PRESETS)
    setup = (REPO / "setup.py").read_text(encoding="utf-8")
    assert '"meshlab_arap_sphere.filters": "filters"' in setup
    # build/ and dist/ are pip's scratch copies of the package, not sources.
    not_sources = {".git", "tests", "build", "dist"}
    copies = [p for p in REPO.rglob("*.mlx")
              if not_sources.isdisjoint(p.relative_to(REPO).parts)
              and pathlib.Path(PRESET_DIR) not in p.parents]
    assert not copies
