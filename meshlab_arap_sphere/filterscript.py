"""MeshLab filter scripts (.mlx) that mix native MeshLab filters and ours.

Format
------
A MeshLab ``<FilterScript>`` whose steps are, in any order:

* ``<filter name="Display Name">`` with MeshLab ``<Param type=... name=... value=.../>``
  children: a native MeshLab filter, run by pymeshlab with MeshLab's own
  parameter handling (absolute ``RichAbsPerc`` values, enum indices).
* ``<pyfilter name="python_name">`` with ``<Param name=... value=.../>``
  children (``type`` optional): one of our filters
  (:func:`meshlab_arap_sphere.plugin.filter_list`).  MeshLab and pymeshlab
  read only ``<filter>`` elements and skip these, so such a script still
  loads in MeshLab (which runs only its native steps).  Length parameters
  are written ``type="RichAbsPerc"`` (absolute) or ``type="RichPercentage"``
  (percent of the bounding-box diagonal).

Safety
------
Scripts come from other people.  Before anything runs, :func:`parse_filter_script`
refuses files over ``MAX_SCRIPT_BYTES``, any DTD other than the bare
``<!DOCTYPE FilterScript>`` (so no entity definitions, no internal subset,
no external DTD or entity), entity references, unknown elements, unknown
filter names (native names are checked against the installed pymeshlab),
unknown parameters and values that do not parse as their type, naming the
script line.  Parsing uses ``xml.parsers.expat`` from the standard library
with entity declarations rejected in a handler as a second guard.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import tempfile

from .errors import ArapSphereError, FilterScriptError

__all__ = ["parse_filter_script", "run_filter_script", "run_parsed_script", "write_filter_script",
           "native_python_name", "add_script_parser", "cmd_script", "MAX_SCRIPT_BYTES", "PRESETS"]

#: Scripts larger than this are refused unread.
MAX_SCRIPT_BYTES = 1 << 20
#: Preset scripts shipped in ``meshlab_arap_sphere/filters/``.
PRESETS = ("sphere_full_chain.mlx", "sphere_raw_scan.mlx", "clean_only.mlx")

_DOCTYPE_OK = re.compile(rb"<!DOCTYPE\s+FilterScript\s*>", re.I)
_BOOL = {"true": True, "false": False}


def preset_path(name):
    """Absolute path of a preset shipped with the package (e.g. 'sphere_raw_scan.mlx')."""
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "filters", name)


# --------------------------------------------------------------------------
# parsing
# --------------------------------------------------------------------------

@dataclasses.dataclass
class Step:
    """One parsed step: ``kind`` 'native' or 'python', its line and parameters.

    Native steps keep the raw ``<Param>`` attribute dicts (re-emitted verbatim
    to pymeshlab); python steps hold resolved keyword arguments.
    """

    kind: str
    name: str
    line: int
    params: object
    python_name: str | None = None


@dataclasses.dataclass
class _Node:
    tag: str
    attrs: dict
    line: int
    children: list


def _read_xml(path):
    """Expat-parse a script into a _Node tree with line numbers; refuse unsafe input."""
    import xml.parsers.expat

    path = os.fspath(path)
    name = os.path.basename(path)
    if not os.path.exists(path):
        raise FilterScriptError(f"filter script {path}: no such file")
    if not os.path.isfile(path):
        raise FilterScriptError(f"filter script {path}: not a file")
    size = os.path.getsize(path)
    if size > MAX_SCRIPT_BYTES:
        raise FilterScriptError(f"{name}: {size} bytes; filter scripts over {MAX_SCRIPT_BYTES} bytes are refused")
    with open(path, "rb") as fh:
        data = fh.read(MAX_SCRIPT_BYTES + 1)
    if not data.strip():
        raise FilterScriptError(f"{name}: the file is empty")

    def line_of(pos):
        return data.count(b"\n", 0, pos) + 1

    for match in re.finditer(rb"<!DOCTYPE", data, re.I):
        if not _DOCTYPE_OK.match(data, match.start()):
            raise FilterScriptError(
                f"{name}: line {line_of(match.start())}: only a bare <!DOCTYPE FilterScript> is allowed "
                "(no internal subset, entity declarations or external DTD)")
    for match in re.finditer(rb"<!ENTITY", data, re.I):
        raise FilterScriptError(f"{name}: line {line_of(match.start())}: entity declarations are refused")

    parser = xml.parsers.expat.ParserCreate()
    parser.SetParamEntityParsing(xml.parsers.expat.XML_PARAM_ENTITY_PARSING_NEVER)
    root = _Node("", {}, 0, [])
    stack = [root]

    def refuse_entity(*_args):
        raise FilterScriptError(f"{name}: line {parser.CurrentLineNumber}: entity declarations are refused")

    def start(tag, attrs):
        node = _Node(tag, dict(attrs), parser.CurrentLineNumber, [])
        stack[-1].children.append(node)
        stack.append(node)

    def end(_tag):
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.EntityDeclHandler = refuse_entity
    parser.UnparsedEntityDeclHandler = refuse_entity
    parser.ExternalEntityRefHandler = lambda *a: 0     # never fetch: an error
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as exc:
        raise FilterScriptError(f"{name}: line {exc.lineno}: not well-formed XML "
                                f"({xml.parsers.expat.ErrorString(exc.code)})") from None
    if len(root.children) != 1 or root.children[0].tag != "FilterScript":
        tag = root.children[0].tag if root.children else "(none)"
        raise FilterScriptError(f"{name}: the root element is <{tag}>, expected <FilterScript>")
    return root.children[0]


# --------------------------------------------------------------------------
# native filter names and parameters
# --------------------------------------------------------------------------

_NAME_MAP = None


def _compute_python_name(display):
    """PyMeshLab's computePythonName (python_utils.cpp): the pre-2022 python name."""
    name = display.lower().replace(" ", "_").replace("/", "_").replace("-", "_")
    return re.sub(r"[().,'\":+]+", "", name)


def _old_to_new():
    global _NAME_MAP
    if _NAME_MAP is None:
        import pymeshlab

        keys = {}
        path = os.path.join(os.path.dirname(pymeshlab.__file__), "keys.txt")
        try:
            with open(path, encoding="utf-8") as fh:
                for line in fh:
                    words = line.split()
                    if len(words) == 2:
                        keys[words[0]] = words[1]
        except OSError:
            pass
        _NAME_MAP = (keys, frozenset(pymeshlab.filter_list()))
    return _NAME_MAP


#: Display names whose python name computePythonName + keys.txt does not give
#: (checked by tests/test_filterscript.py against pymeshlab's own save_filter_script).
EXTRA_DISPLAY_NAMES = {
    "Remove Isolated pieces (wrt Face Num.)": "meshing_remove_connected_component_by_face_number",
    "Remove Isolated pieces (wrt Diameter)": "meshing_remove_connected_component_by_diameter",
    "Re-Orient all faces coherently": "meshing_re_orient_faces_coherently",
}


def native_python_name(display):
    """The pymeshlab python name of a MeshLab filter display name, or None if unknown.

    Uses PyMeshLab's own rule (computePythonName, then the ``keys.txt`` rename
    table shipped with pymeshlab) checked against the installed
    ``pymeshlab.filter_list()``, plus :data:`EXTRA_DISPLAY_NAMES`.
    """
    keys, installed = _old_to_new()
    if display in EXTRA_DISPLAY_NAMES and EXTRA_DISPLAY_NAMES[display] in installed:
        return EXTRA_DISPLAY_NAMES[display]
    old = _compute_python_name(display)
    for candidate in (keys.get(old), old):
        if candidate in installed:
            return candidate
    return None


_PARAM_CACHE = {}


def _native_parameter_names(python_name):
    """Lower-case parameter names pymeshlab knows for a filter (None if it cannot tell)."""
    if python_name not in _PARAM_CACHE:
        import numpy as np
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(np.eye(3), np.array([[0, 1, 2]], dtype=np.int32)), "probe")
        try:
            _PARAM_CACHE[python_name] = frozenset(ms.filter_parameter_values(python_name))
        except Exception:  # noqa: BLE001 - e.g. filters needing two layers
            _PARAM_CACHE[python_name] = None
    return _PARAM_CACHE[python_name]


def _check_number(text, kind, where):
    try:
        value = int(text) if kind == "int" else float(text)
    except (TypeError, ValueError):
        raise FilterScriptError(f"{where}: value {text!r} is not {'an integer' if kind == 'int' else 'a number'}") from None
    if kind == "float" and value != value:
        raise FilterScriptError(f"{where}: value {text!r} is not a number")
    return value


def _check_native_param(attrs, where):
    """Validate one native <Param> by its MeshLab type (MeshLab would drop a bad one silently)."""
    ptype = attrs.get("type")
    if ptype is None:
        raise FilterScriptError(f"{where}: <Param> without a type")
    numeric = {"RichInt": ["value"], "RichMesh": ["value"], "RichFloat": ["value"],
               "RichDynamicFloat": ["value", "min", "max"], "RichAbsPerc": ["value", "min", "max"],
               "RichColor": ["r", "g", "b", "a"], "RichPosition": ["x", "y", "z"],
               "RichDirection": ["x", "y", "z"], "RichPoint3f": ["x", "y", "z"],
               "RichMatrix44f": [f"val{i}" for i in range(16)]}
    if ptype == "RichBool":
        if attrs.get("value") not in _BOOL:
            raise FilterScriptError(f"{where}: RichBool value must be 'true' or 'false', got {attrs.get('value')!r}")
    elif ptype in numeric:
        kind = "int" if ptype in ("RichInt", "RichMesh", "RichColor") else "float"
        for key in numeric[ptype]:
            if key not in attrs:
                raise FilterScriptError(f"{where}: {ptype} needs attribute {key!r}")
            _check_number(attrs[key], kind, f"{where} ({key})")
    elif ptype == "RichEnum":
        index = _check_number(attrs.get("value"), "int", where)
        card = attrs.get("enum_cardinality")
        if card is not None and not 0 <= index < _check_number(card, "int", where):
            raise FilterScriptError(f"{where}: enum index {index} out of range 0..{int(card) - 1}")
    elif ptype in ("RichString", "RichOpenFile", "RichSaveFile"):
        if "value" not in attrs:
            raise FilterScriptError(f"{where}: {ptype} needs attribute 'value'")
    else:
        raise FilterScriptError(f"{where}: parameter type {ptype!r} is not supported")


def _python_param(spec, attrs, where):
    """Value of one of our <Param> elements, parsed by the filter's declared kind."""
    import pymeshlab

    name = attrs.get("name")
    param = spec.param(name)
    if param is None:
        raise FilterScriptError(f"{where}: {spec.name} has no parameter {name!r}; parameters are "
                                f"{', '.join(p.name for p in spec.params) or '(none)'}")
    if "value" not in attrs:
        raise FilterScriptError(f"{where}: parameter {name!r} has no value")
    text, ptype = attrs["value"], attrs.get("type")
    if param.kind == "bool":
        if text not in _BOOL:
            raise FilterScriptError(f"{where}: {name} must be 'true' or 'false', got {text!r}")
        value = _BOOL[text]
    elif param.kind == "int":
        value = _check_number(text, "int", f"{where} ({name})")
    elif param.kind == "float":
        value = _check_number(text, "float", f"{where} ({name})")
    elif param.kind == "length":
        number = _check_number(text, "float", f"{where} ({name})")
        if ptype == "RichPercentage":
            value = pymeshlab.PercentageValue(number)
        elif ptype in (None, "RichAbsPerc"):
            value = pymeshlab.PureValue(number)
        else:
            raise FilterScriptError(f"{where}: {name} is a length: type must be RichAbsPerc or RichPercentage")
    elif param.kind == "enum" and ptype == "RichEnum" and "enum_cardinality" in attrs:
        index = _check_number(text, "int", f"{where} ({name})")
        value = attrs.get(f"enum_val{index}", index)
    else:
        value = text
    try:
        return name, param.coerce(value, spec.name)
    except FilterScriptError as exc:
        raise FilterScriptError(f"{where}: {exc}") from None


def parse_filter_script(path):
    """Parse and validate a .mlx script; nothing is run.

    Returns
    -------
    list of Step

    Raises
    ------
    FilterScriptError
        Missing/oversized/unsafe/malformed file, unknown element, filter or
        parameter, or a bad value; the message gives ``<file>: line N: ...``.
    """
    from .plugin import FILTERS

    name = os.path.basename(os.fspath(path))
    root = _read_xml(path)
    steps = []
    for node in root.children:
        where = f"{name}: line {node.line}"
        if node.tag not in ("filter", "pyfilter"):
            raise FilterScriptError(f"{where}: unexpected element <{node.tag}>; expected <filter> or <pyfilter>")
        fname = node.attrs.get("name")
        if not fname:
            raise FilterScriptError(f"{where}: <{node.tag}> without a name")
        for child in node.children:
            if child.tag != "Param":
                raise FilterScriptError(f"{name}: line {child.line}: unexpected element <{child.tag}> in a filter")
        if node.tag == "pyfilter":
            spec = FILTERS.get(fname)
            if spec is None:
                raise FilterScriptError(f"{where}: unknown filter {fname!r}; our filters are "
                                        f"{', '.join(FILTERS)}")
            params = dict(_python_param(spec, c.attrs, f"{name}: line {c.line}") for c in node.children)
            steps.append(Step("python", fname, node.line, params))
            continue
        if fname in FILTERS:
            raise FilterScriptError(f"{where}: {fname!r} is one of our filters: write it as <pyfilter "
                                    f"name={fname!r}> (MeshLab would stop at an unknown <filter>)")
        python_name = native_python_name(fname)
        if python_name is None:
            raise FilterScriptError(f"{where}: unknown MeshLab filter {fname!r} (not in this pymeshlab; "
                                    "MeshLab display names are case-sensitive)")
        known = _native_parameter_names(python_name)
        raw = []
        for child in node.children:
            pwhere = f"{name}: line {child.line}: {fname}"
            pname = child.attrs.get("name")
            if not pname:
                raise FilterScriptError(f"{pwhere}: <Param> without a name")
            if known is not None and pname.lower() not in known:
                raise FilterScriptError(f"{pwhere}: unknown parameter {pname!r}; it takes "
                                        f"{', '.join(sorted(known)) or 'no parameters'}")
            _check_native_param(child.attrs, f"{pwhere}: parameter {pname!r}")
            raw.append(dict(child.attrs))
        steps.append(Step("native", fname, node.line, raw, python_name))
    return steps


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------

def _param_element(spec, name, value):
    import xml.etree.ElementTree as ET

    import pymeshlab

    param = spec.param(name)
    attrs = {"name": name}
    if param.kind == "length":
        attrs["type"] = "RichPercentage" if isinstance(value, pymeshlab.PercentageValue) else "RichAbsPerc"
        attrs["value"] = repr(float(value.value()))
    elif param.kind == "bool":
        attrs.update(type="RichBool", value="true" if value else "false")
    elif param.kind == "int":
        attrs.update(type="RichInt", value=str(int(value)))
    elif param.kind == "float":
        attrs.update(type="RichFloat", value=repr(float(value)))
    else:
        attrs.update(type="RichString", value=str(value))
    return ET.Element("Param", attrs)


def write_filter_script(path, steps):
    """Write a .mlx file atomically.

    Parameters
    ----------
    path : str
    steps : list
        ``xml.etree`` ``<filter>`` Elements (native, written as given) and
        ``(name, params)`` tuples for our filters (written as ``<pyfilter>``).
    """
    import xml.etree.ElementTree as ET

    from .meshio import atomic_write_text
    from .plugin import FILTERS

    root = ET.Element("FilterScript")
    for step in steps:
        if isinstance(step, tuple):
            name, params = step
            spec = FILTERS[name]
            element = ET.SubElement(root, "pyfilter", {"name": name})
            for key, value in params.items():
                element.append(_param_element(spec, key, value))
        else:
            root.append(step)
    ET.indent(root, space=" ")
    text = "<!DOCTYPE FilterScript>\n" + ET.tostring(root, encoding="unicode") + "\n"
    atomic_write_text(os.fspath(path), text)


# --------------------------------------------------------------------------
# running
# --------------------------------------------------------------------------

def _run_native(ms, steps):
    """Run consecutive native steps through pymeshlab's own script runner, keeping the history."""
    import xml.etree.ElementTree as ET

    import pymeshlab

    from .plugin import MeshSet

    history = ms._native_script_elements() if isinstance(ms, MeshSet) else []
    run = ET.Element("FilterScript")
    for step in steps:
        element = ET.SubElement(run, "filter", {"name": step.name})
        for attrs in step.params:
            ET.SubElement(element, "Param", attrs)

    fd, tmp = tempfile.mkstemp(suffix=".mlx")
    os.close(fd)
    ET.ElementTree(run).write(tmp, encoding="unicode")
    try:
        from .plugin import quiet_stderr
        with quiet_stderr():
            pymeshlab.MeshSet.load_filter_script(ms, tmp)
        pymeshlab.MeshSet.apply_filter_script(ms)
    except Exception as exc:
        first, last = steps[0].line, steps[-1].line
        lines = f"line {first}" if first == last else f"lines {first}-{last}"
        if ms.mesh_number():
            try:       # reset pymeshlab's logger state (notes: robustness gotchas)
                pymeshlab.MeshSet.apply_filter(ms, "get_topological_measures")
            except Exception:  # noqa: BLE001
                pass
        raise FilterScriptError(f"native MeshLab step(s) at {lines} failed: "
                                f"{' '.join(str(exc).split())[:200]}") from None
    finally:
        os.unlink(tmp)
    if isinstance(ms, MeshSet):      # load_filter_script replaced the history: restore + append
        ms._set_native_history(history + list(run))


def run_parsed_script(ms, steps, log=None):
    """Run parsed steps on ``ms``; return one entry per step (dict or None for native steps)."""
    results, native = [], []
    for step in steps + [None]:
        if step is not None and step.kind == "native":
            native.append(step)
            continue
        if native:
            if log:
                log(f"native: {', '.join(s.name for s in native)}")
            _run_native(ms, native)
            results.extend([None] * len(native))
            native = []
        if step is None:
            break
        if log:
            log(f"python: {step.name}")
        try:
            results.append(ms.apply_filter(step.name, **step.params))
        except ArapSphereError as exc:
            raise type(exc)(f"line {step.line}: {step.name}: {exc}") from None
    return results


def run_filter_script(path, ms=None, log=None):
    """Validate, then run, a .mlx script on a MeshSet.

    Parameters
    ----------
    path : str
    ms : meshlab_arap_sphere.MeshSet, optional
        The mesh set to work on (a new, empty one if None).
    log : callable(str), optional

    Returns
    -------
    ms : MeshSet
    results : list
        Per step: the filter's result dict (ours) or None (native steps).
    """
    from .plugin import MeshSet

    steps = parse_filter_script(path)
    if ms is None:
        ms = MeshSet()
    return ms, run_parsed_script(ms, steps, log=log)


# --------------------------------------------------------------------------
# command line: arap-sphere script SCRIPT.mlx INPUT -o OUTPUT
# --------------------------------------------------------------------------

def add_script_parser(subparsers):
    """Register ``arap-sphere script``."""
    p = subparsers.add_parser(
        "script",
        help="run a MeshLab .mlx filter script (native and spherical steps) on one mesh",
        description="Validate SCRIPT (refused before anything runs if unsafe, malformed or naming "
                    "an unknown filter or parameter), run it on INPUT and write the current layer "
                    "to OUTPUT: the certified sphere when the script maps one. Presets: "
                    + ", ".join(PRESETS) + f" in {os.path.dirname(preset_path(PRESETS[0]))}")
    p.add_argument("script", metavar="SCRIPT.mlx", help="filter script (or a preset's file name)")
    p.add_argument("input", metavar="INPUT", help="input mesh (any format pymeshlab reads)")
    p.add_argument("-o", "--output", metavar="OUTPUT", required=True,
                   help="output mesh (.ply .obj .off .stl); never the input")
    p.add_argument("--report", metavar="REPORT.json", help="JSON report: per-step results")
    p.add_argument("--cleaned", metavar="CLEANED",
                   help="also write the sphere's source layer (same faces and vertex order as OUTPUT)")
    p.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    p.set_defaults(func=cmd_script)


def cmd_script(args, log):
    """Run ``arap-sphere script``; see :func:`add_script_parser`.  Returns the exit code."""
    from .cli import PathError, _same_path, check_io_paths

    script = args.script
    if not os.path.exists(script) and os.path.exists(preset_path(os.path.basename(script))) \
            and os.path.dirname(script) == "":
        script = preset_path(script)
    check_io_paths(args.input, args.output, args.cleaned, args.report)
    for target in (args.output, args.cleaned, args.report):
        if target is not None and os.path.exists(script) and _same_path(target, script):
            raise PathError(f"{target} is the script file; refusing to overwrite it")

    report = run_script_file(script, args.input, args.output, report_path=args.report,
                             cleaned_path=args.cleaned, log=log)
    cert = report.get("certificate") or {}
    summary = f"{os.path.basename(args.input)}: {report['vertices']} vertices"
    if cert:
        summary += f", {cert.get('flipped')} flips, certified"
    print(summary + f" (script {os.path.basename(script)})", flush=True)
    return 0


def run_script_file(script, input_path, output_path, *, report_path=None, cleaned_path=None,
                    log=None):
    """Run a .mlx script on a mesh file and write the current layer.

    Parameters
    ----------
    script : str
        The .mlx file (validated completely before anything runs).
    input_path, output_path : str
    report_path : str, optional
        JSON report: per-step results, certificate, vertices, faces.
    cleaned_path : str, optional
        The sphere's source layer (same faces and vertex order as OUTPUT);
        needs a script that maps a sphere.
    log : callable(str), optional

    Returns
    -------
    dict
        The report (``certificate`` is None when the script maps no sphere;
        ``mesh_changed_by_cleaning`` tells whether the source layer differs
        from the input).

    Raises
    ------
    FilterScriptError, ArapSphereError, CertificationError
        Nothing is written then.
    """
    log = log or (lambda _message: None)
    from .cli import PathError
    steps = parse_filter_script(script)            # validates everything before any work
    log(f"{os.path.basename(script)}: {len(steps)} steps validated")

    import numpy as np
    import pymeshlab

    from .meshio import atomic_write_text, load_mesh, save_mesh
    from .metrics import certify
    from .pipeline import _jsonable
    from .plugin import MeshSet

    V, F = load_mesh(input_path)
    ms = MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F), os.path.splitext(os.path.basename(input_path))[0])
    results = run_parsed_script(ms, steps, log=log)

    def arrays(mesh_id):
        mesh = ms.mesh(mesh_id)
        mesh.compact()
        return (np.array(mesh.vertex_matrix(), dtype=np.float64),
                np.array(mesh.face_matrix(), dtype=np.int64),
                np.array(mesh.face_scalar_array(), dtype=np.float64) if mesh.has_face_scalar() else None)

    layers = ms.sphere_layers()
    if cleaned_path is not None and layers is None:
        raise PathError("--cleaned needs a script that maps a sphere (generate_spherical_parametrization_arap)")
    U, G, quality = arrays(ms.current_mesh_id())
    certificate = None
    if layers is not None and ms.current_mesh_id() == layers[1]:
        certificate = certify(U, G)
        if not certificate.certified:
            from .errors import CertificationError
            raise CertificationError("the sphere map is not certified: " + "; ".join(certificate.reasons))
    changed = True
    if layers is not None:
        Vs, Fs, qs = arrays(layers[0])
        changed = not (Vs.shape == V.shape and np.array_equal(Fs, F) and np.array_equal(Vs, V))
    report = {"script": os.path.abspath(script), "input": os.path.abspath(input_path),
              "output": os.path.abspath(output_path),
              "steps": [{"line": s.line, "kind": s.kind, "name": s.name, "result": r}
                        for s, r in zip(steps, results)],
              "certificate": certificate.as_dict() if certificate else None,
              "mesh_changed_by_cleaning": bool(changed),
              "vertices": int(len(U)), "faces": int(len(G))}
    written = []
    try:
        save_mesh(output_path, U, G, face_quality=quality)
        written.append(output_path)
        if cleaned_path is not None:
            save_mesh(cleaned_path, Vs, Fs, face_quality=qs)
            written.append(cleaned_path)
        if report_path is not None:
            atomic_write_text(report_path, json.dumps(_jsonable(report), indent=1))
    except BaseException:
        for path in written:
            try:
                os.remove(path)
            except OSError:
                pass
        raise
    return _jsonable(report)
