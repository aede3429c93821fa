"""Running parsed filter scripts on a MeshSet: native runs through pymeshlab's own script
runner (MeshLab's exact parameter semantics), our steps through ``apply_filter``."""
from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET

import pymeshlab

from ..errors import ArapSphereError, FilterScriptError
from .layers import quiet_stderr

__all__ = ["run_parsed_script"]



def _run_native(ms, steps):
    """Run consecutive native steps through pymeshlab's own script runner, keeping the history."""
    keeps_history = hasattr(ms, "_set_native_history")     # our MeshSet, not a plain one
    history = ms._native_script_elements() if keeps_history else []
    run = ET.Element("FilterScript")
    for step in steps:
        element = ET.SubElement(run, "filter", {"name": step.name})
        for attrs in step.params:
            ET.SubElement(element, "Param", attrs)

    fd, tmp = tempfile.mkstemp(suffix=".mlx")
    os.close(fd)
    ET.ElementTree(run).write(tmp, encoding="unicode")
    try:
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
    if keeps_history:      # load_filter_script replaced the history: restore + append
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
