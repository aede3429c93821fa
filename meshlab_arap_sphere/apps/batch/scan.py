"""Scanning INDIR for input meshes and planning where each one's outputs go."""
from __future__ import annotations

import dataclasses
import fnmatch
import os

from ...errors import BatchError
from .files import OUTDIR_MARKER, THUMB_SUFFIX, inside

#: Surface-mesh formats pymeshlab reads that are looked for by default (case-insensitive).
#: Point-cloud formats (.xyz, .pts, .ptx, .e57, .asc) are left out: they have no faces.
MESH_EXTENSIONS = (".obj", ".ply", ".off", ".stl", ".3ds", ".3mf", ".dae", ".wrl", ".x3d",
                   ".x3dv", ".ctm", ".gltf", ".glb", ".gts", ".tri", ".vmi")


@dataclasses.dataclass
class Job:
    """One input mesh and where its outputs go (absolute paths)."""
    rel: str                 # path relative to INDIR, '/'-separated (the summary's 'path')
    input: str
    size: int
    out_dir: str
    sphere: str
    report: str
    cleaned: str
    thumbnail: str = ""      # <name>.thumb.png (written only with --thumbnails)


def matches(name, rel, patterns):
    if not patterns:
        return os.path.splitext(name)[1].lower() in MESH_EXTENSIONS
    return any(fnmatch.fnmatch(name.lower(), p.lower()) or fnmatch.fnmatch(rel.lower(), p.lower())
               for p in patterns)


def scan_inputs(indir, outdir, patterns=None):
    """Find the input meshes below ``indir``.

    Parameters
    ----------
    indir, outdir : str
    patterns : list of str, optional
        ``fnmatch`` globs matched (case-insensitively) against the file name or
        the '/'-separated path relative to INDIR; default: the extensions in
        :data:`MESH_EXTENSIONS`.

    Returns
    -------
    inputs : list of (rel, path, size)
        Sorted by ``rel``.  ``path`` is as walked (symlinks inside INDIR kept).
    skipped : list of dict
        ``{"path": rel, "reason": ...}`` for symlinks pointing outside INDIR,
        broken symlinks, directory loops, files reachable twice, unreadable
        folders and OUTDIR itself.
    """
    root = os.path.realpath(indir)
    out_real = os.path.realpath(outdir)
    visited_dirs = set()
    seen_files = {}
    inputs, skipped = [], []

    def walk(path, rel):
        try:
            st = os.stat(path)
        except OSError as exc:
            skipped.append({"path": rel or ".", "reason": f"cannot read folder ({exc.strerror})"})
            return
        key = (st.st_dev, st.st_ino)
        if key in visited_dirs:
            skipped.append({"path": rel, "reason": "folder already visited (symlink loop or "
                                                   "second link to the same folder)"})
            return
        visited_dirs.add(key)
        try:
            with os.scandir(path) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as exc:
            skipped.append({"path": rel or ".", "reason": f"cannot list folder ({exc.strerror})"})
            return
        for entry in entries:
            sub = f"{rel}/{entry.name}" if rel else entry.name
            real = os.path.realpath(entry.path)
            try:
                is_link = entry.is_symlink()
                if is_link and not inside(real, root):
                    skipped.append({"path": sub, "reason": f"symlink to {real}, outside INDIR"})
                    continue
                if inside(real, out_real):
                    if entry.is_dir():
                        skipped.append({"path": sub, "reason": "inside OUTDIR (not scanned)"})
                    continue
                if entry.is_dir():
                    if os.path.exists(os.path.join(entry.path, OUTDIR_MARKER)):
                        skipped.append({"path": sub, "reason": "an arap-sphere batch OUTDIR "
                                                               "(not scanned)"})
                        continue
                    walk(entry.path, sub)
                elif entry.is_file():
                    if not matches(entry.name, sub, patterns):
                        continue
                    if real in seen_files:
                        skipped.append({"path": sub, "reason": f"same file as {seen_files[real]}"})
                        continue
                    seen_files[real] = sub
                    inputs.append((sub, entry.path, entry.stat().st_size))
                elif is_link and not os.path.exists(entry.path):
                    if matches(entry.name, sub, patterns):
                        skipped.append({"path": sub, "reason": "broken symlink"})
            except OSError as exc:
                skipped.append({"path": sub, "reason": f"cannot stat ({exc.strerror})"})

    walk(indir, "")
    inputs.sort()
    return inputs, skipped


def plan_jobs(inputs, outdir):
    """Assign output paths (mirroring the tree) to the scanned inputs.

    Raises
    ------
    BatchError
        Never for a single input; a folder whose resolved output location would
        leave OUTDIR is reported per job by :func:`check_job_paths`.
    """
    stems = {}
    for rel, _path, _size in inputs:
        d, name = os.path.split(rel)
        key = (d, os.path.splitext(name)[0].lower())
        stems[key] = stems.get(key, 0) + 1
    jobs = []
    for rel, path, size in inputs:
        d, name = os.path.split(rel)
        stem = os.path.splitext(name)[0]
        base = name if stems[(d, stem.lower())] > 1 else stem
        out_dir = os.path.join(os.path.abspath(outdir), *d.split("/")) if d else os.path.abspath(outdir)
        jobs.append(Job(rel=rel, input=os.path.abspath(path), size=size, out_dir=out_dir,
                        sphere=os.path.join(out_dir, base + ".sphere.ply"),
                        report=os.path.join(out_dir, base + ".report.json"),
                        cleaned=os.path.join(out_dir, base + ".cleaned.ply"),
                        thumbnail=os.path.join(out_dir, base + THUMB_SUFFIX)))
    return jobs


def check_job_paths(job, outdir):
    """Create the job's output folder after checking it resolves below OUTDIR.

    Raises
    ------
    BatchError
        The output folder (through a pre-existing symlink) would be outside OUTDIR,
        or an output would be the input file.
    """
    out_real = os.path.realpath(outdir)
    if not inside(os.path.realpath(job.out_dir), out_real):
        raise BatchError(f"output folder {job.out_dir} resolves to "
                         f"{os.path.realpath(job.out_dir)}, outside OUTDIR")
    os.makedirs(job.out_dir, exist_ok=True)
    if not inside(os.path.realpath(job.out_dir), out_real):   # raced with a symlink swap
        raise BatchError(f"output folder {job.out_dir} resolves outside OUTDIR")
    in_real = os.path.realpath(job.input)
    for p in (job.sphere, job.report, job.cleaned, job.thumbnail):
        if p and os.path.realpath(p) == in_real:
            raise BatchError(f"output {p} would overwrite the input")
