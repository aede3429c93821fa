"""The batch's record: rows of ``summary.csv`` / ``summary.json``, and ``--resume``'s test
of whether an earlier result is complete and valid."""
from __future__ import annotations

import csv
import io
import json
import os

from ...mesh.io import atomic_write_text
from .files import SUMMARY_CSV, SUMMARY_JSON, file_record

SUMMARY_FIELDS = ("path", "status", "reason", "vertices", "seconds", "radius",
                  "D_area", "D_angle", "D_rigidity", "flips")


def load_valid_report(job, resolved_options, script_record, thumbnails=False):
    """The report of ``job`` if its outputs are complete and valid for these options, else None.

    With ``thumbnails`` the recorded ``<name>.thumb.png`` must exist unchanged too;
    without, the thumbnail is not looked at.
    """
    try:
        with open(job.report, encoding="utf-8") as fh:
            report = json.load(fh)
        batch = report["batch"]
        if not report["certificate"]["certified"]:
            return None
        st = os.stat(job.input)
        if batch["input"]["size"] != st.st_size or batch["input"]["mtime_ns"] != st.st_mtime_ns:
            return None
        if batch.get("options") != resolved_options or batch.get("script") != script_record:
            return None
        if file_record(job.sphere) != batch["sphere"]:
            return None
        if batch.get("cleaned"):
            if file_record(job.cleaned) != batch["cleaned"]:
                return None
        elif os.path.exists(job.cleaned):
            return None
        if thumbnails and (not batch.get("thumbnail")
                           or file_record(job.thumbnail) != batch["thumbnail"]):
            return None
        return report
    except (OSError, ValueError, KeyError, TypeError):
        return None


def row_from_report(rel, status, reason, seconds, report):
    report = report or {}
    metrics = report.get("metrics") or {}
    cert = report.get("certificate") or {}
    vertices = report.get("vertices")
    if vertices is None and isinstance(report.get("input"), dict):   # a failed run's report
        vertices = report["input"].get("vertices")
    return {"path": rel, "status": status, "reason": reason, "vertices": vertices,
            "seconds": None if seconds is None else round(float(seconds), 3),
            "radius": report.get("radius"), "D_area": metrics.get("D_area"),
            "D_angle": metrics.get("D_angle"), "D_rigidity": metrics.get("D_rigidity"),
            "flips": cert.get("flipped")}


def read_report(path):
    if not path:
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def write_summary(outdir, rows, meta):
    """Write ``summary.csv`` and ``summary.json`` atomically (rows sorted by path)."""
    rows = sorted(rows, key=lambda r: r["path"])
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=SUMMARY_FIELDS, extrasaction="ignore",
                            lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else
                             repr(row[k]) if isinstance(row[k], float) else row[k])
                         for k in SUMMARY_FIELDS})
    atomic_write_text(os.path.join(outdir, SUMMARY_CSV), buf.getvalue())
    atomic_write_text(os.path.join(outdir, SUMMARY_JSON),
                      json.dumps(dict(meta, inputs=rows), indent=1))
