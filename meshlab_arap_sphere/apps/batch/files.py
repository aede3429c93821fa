"""Small file helpers of the batch: hashes, removal, temporary names and leftovers.

Every file below OUTDIR is written under a hidden temporary name and renamed;
:func:`remove_leftover_temps` deletes what an interrupted batch left.
"""
from __future__ import annotations

import glob
import os
import shutil

TMP_TAG = ".batch-tmp"
THUMB_SUFFIX = ".thumb.png"
#: pixel size of a ``--thumbnails`` render (width, height).
THUMB_SIZE = (400, 200)
LOCK_NAME = ".arap-sphere-batch.lock"
#: every OUTDIR holds this file; scans never enter a folder that does
OUTDIR_MARKER = ".arap-sphere-outdir"
SUMMARY_CSV = "summary.csv"
SUMMARY_JSON = "summary.json"


def mark_outdir(outdir):
    """Mark ``outdir`` as a batch OUTDIR (so that no later scan takes its files for inputs)."""
    path = os.path.join(outdir, OUTDIR_MARKER)
    if not os.path.exists(path):
        with open(path, "w", encoding="utf-8") as fh:
            fh.write("arap-sphere batch output folder: batches do not scan it for inputs\n")


def one_line(text):
    return " ".join(str(text).split())


def inside(path, root):
    """True if the resolved ``path`` is ``root`` or below it (both already resolved)."""
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def sha256(path):
    import hashlib                  # here: the command line imports this module for `run` too

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_record(path):
    return {"size": os.path.getsize(path), "sha256": sha256(path)}


def remove(path):
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def temp_names(job):
    """Hidden temporary names the worker uses (removed on every outcome)."""
    d = job["out_dir"] if isinstance(job, dict) else job.out_dir
    cleaned = job["cleaned"] if isinstance(job, dict) else job.cleaned
    report = job["report"] if isinstance(job, dict) else job.report
    return (os.path.join(d, "." + os.path.basename(cleaned) + TMP_TAG + ".ply"),
            os.path.join(d, "." + os.path.basename(report) + TMP_TAG + ".json"))


def remove_leftover_temps(outdir):
    """Delete temporary files an interrupted batch left below OUTDIR; return their count.

    Only hidden files of the shapes this package and :mod:`meshlab_arap_sphere.mesh.io` create
    (and the latter's staging folders)
    (``.<output name>.<random>...``) are removed.  Call it only while holding
    the OUTDIR lock.
    """
    ours = (".sphere.ply.", ".cleaned.ply.", ".report.json.", THUMB_SUFFIX + ".", TMP_TAG,
            "." + SUMMARY_CSV + ".", "." + SUMMARY_JSON + ".")
    from ...mesh.io import STAGING_PREFIX

    count = 0
    for dirpath, dirnames, filenames in os.walk(outdir):
        for name in [d for d in dirnames if d.startswith(STAGING_PREFIX)]:
            shutil.rmtree(os.path.join(dirpath, name), ignore_errors=True)
            dirnames.remove(name)
            count += 1
        for name in filenames:
            if name.startswith(".") and name != LOCK_NAME and any(s in name for s in ours):
                remove(os.path.join(dirpath, name))
                count += 1
    return count


def remove_job_temps(job):
    for p in temp_names(job):
        remove(p)
    finals = [job["sphere"], job["cleaned"], job["report"], *temp_names(job)]
    if job.get("thumbnail"):
        finals.append(job["thumbnail"])
    for final in finals:
        pattern = os.path.join(os.path.dirname(final), glob.escape("." + os.path.basename(final)) + ".*")
        for p in glob.glob(pattern):
            remove(p)
