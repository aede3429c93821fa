"""MeshLab filter scripts (.mlx) that mix native MeshLab filters and ours.

Format
------
A MeshLab ``<FilterScript>`` whose steps are, in any order:

* ``<filter name="Display Name">`` with MeshLab ``<Param type=... name=... value=.../>``
  children: a native MeshLab filter, run by pymeshlab with MeshLab's own
  parameter handling (absolute ``RichAbsPerc`` values, enum indices).
* ``<pyfilter name="python_name">`` with ``<Param name=... value=.../>``
  children (``type`` optional): one of our filters
  (:func:`meshlab_arap_sphere.meshlab.filters.filter_list`).  MeshLab and pymeshlab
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
import os
import re
import xml.etree.ElementTree as ET

import pymeshlab

from ..errors import FilterScriptError
from ..mesh.io import atomic_write_text
from ..presets import PRESETS, preset_path, resolve_script  # noqa: F401  (re-exported)
from . import sphere_filters  # noqa: F401  (registers our filters in FILTERS)
from . import collection_filters  # noqa: F401,I001  (then the collection ones)
from .filters import FILTERS

__all__ = ["parse_filter_script", "write_filter_script", "native_python_name", "preset_path",
           "MAX_SCRIPT_BYTES", "PRESETS", "Step"]

#: Scripts larger than this are refused unread.
MAX_SCRIPT_BYTES = 1 << 20
_DOCTYPE_OK = re.compile(rb"<!DOCTYPE\s+FilterScript\s*>", re.I)
_BOOL = {"true": True, "false": False}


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

    Parameters
    ----------
    path : str or os.PathLike
        The script, or the bare name of a shipped preset ('sphere_full_chain.mlx').

    Returns
    -------
    list of Step

    Raises
    ------
    FilterScriptError
        Missing/oversized/unsafe/malformed file, unknown element, filter or
        parameter, or a bad value; the message gives ``<file>: line N: ...``.
    """
    path = resolve_script(os.fspath(path))
    name = os.path.basename(path)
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
