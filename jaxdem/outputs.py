"""Run outputs that survive: checked before anything is compiled, written as one set.

Contract
--------
* :func:`check_output_dir` runs before any compilation.  The path must not be a
  file; it must exist and be empty, or be creatable; the place must be
  writable (a probe file is written and removed).  A directory that holds
  anything is refused unless ``force`` -- two runs never mix -- and with
  ``force`` every file of an earlier run that this run does not write is
  removed when the new set lands.  Every failure raises :class:`OutputError`
  (a ``ValueError``) whose message names ``out`` and the path.
* :func:`write_set` writes a set of files ``{name: bytes}``: each goes to a
  staging folder inside the directory first (written, flushed and fsynced),
  then all are renamed into place, ``summary.json`` last, so a full disk or a
  crash never leaves a truncated file: either the old file or the complete new
  one is there, and ``summary.json`` lists the files of its run with their
  sizes and SHA-256 digests (``files``), which :func:`verify_set` checks.
* :func:`atomic_write` is one file the same way (checkpoints).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid

__all__ = ["OutputError", "check_output_dir", "write_set", "verify_set", "atomic_write",
           "RUN_FILES", "write_csv", "write_study_table", "study_arguments", "save_figure",
           "pyplot"]

#: Every file a run may write into its output directory (an earlier run's files
#: that the new set does not contain are removed with ``force``).
RUN_FILES = ("summary.json", "replicas.csv", "diffusion_curves.csv", "checkpoint.npz")

_STAGING_PREFIX = ".jaxdem-staging-"


class OutputError(ValueError):
    """An output directory or file that cannot be used or written."""


def _fail(path, why):
    raise OutputError(f"out: {why}: {path!r}")


def check_output_dir(path, force: bool = False, allow=()) -> str:
    """Validate ``path`` for a run's outputs (see the module docstring).

    ``allow``: names that may already be there without ``force`` (a resumed
    run's own checkpoint).  Returns the absolute path; creates the directory.
    """
    path = os.path.abspath(os.fspath(path))
    if os.path.exists(path) and not os.path.isdir(path):
        _fail(path, "is a file, not a directory")
    if os.path.isdir(path):
        present = sorted(n for n in os.listdir(path) if not n.startswith(_STAGING_PREFIX))
        others = [n for n in present if n not in allow]
        if others and not force:
            shown = ", ".join(others[:4]) + (", ..." if len(others) > 4 else "")
            _fail(path, f"directory is not empty ({shown}); give --force to replace an "
                        f"earlier run's results, or another directory")
        for name in present:
            if os.path.isdir(os.path.join(path, name)) and name in RUN_FILES:
                _fail(os.path.join(path, name), "is a directory where a result file goes")
    else:
        try:
            os.makedirs(path)
        except OSError as exc:
            _fail(path, f"cannot create the directory ({exc.strerror})")
    probe = os.path.join(path, f"{_STAGING_PREFIX}probe-{uuid.uuid4().hex}")
    try:
        with open(probe, "wb") as fh:
            fh.write(b"jaxdem")
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        _fail(path, f"cannot write into the directory ({exc.strerror})")
    finally:
        try:
            os.remove(probe)
        except OSError:
            pass
    return path


def _write_synced(path, data: bytes):
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _digest(data: bytes) -> dict:
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def file_manifest(files: dict) -> dict:
    """{name: {bytes, sha256}} of a set of files (summary.json's ``files``)."""
    return {name: _digest(data) for name, data in files.items()}


def write_set(path, files: dict, last: str = "summary.json", keep=()):
    """Write ``files`` ({name: bytes}) into directory ``path`` as one set (module
    docstring); then remove :data:`RUN_FILES` of an earlier run that this set does
    not contain, except those named in ``keep`` (this run's checkpoint)."""
    path = os.path.abspath(os.fspath(path))
    staging = os.path.join(path, f"{_STAGING_PREFIX}{uuid.uuid4().hex}")
    try:
        os.makedirs(staging)
        for name, data in files.items():
            _write_synced(os.path.join(staging, name), data)
        order = sorted(files, key=lambda n: n == last)
        for name in order:
            target = os.path.join(path, name)
            if os.path.isdir(target):
                _fail(target, "is a directory where a result file goes")
            os.replace(os.path.join(staging, name), target)
    except OSError as exc:
        raise OutputError(f"out: cannot write results into {path!r} ({exc.strerror or exc}); "
                          "nothing of this run's set was left half-written") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    for name in RUN_FILES:
        if name not in files and name not in keep and os.path.isfile(os.path.join(path, name)):
            try:
                os.remove(os.path.join(path, name))
            except OSError:
                pass


def verify_set(path, manifest: dict) -> list:
    """Names in ``manifest`` whose file in ``path`` is missing or differs."""
    bad = []
    for name, want in manifest.items():
        try:
            with open(os.path.join(path, name), "rb") as fh:
                if _digest(fh.read()) != want:
                    bad.append(name)
        except OSError:
            bad.append(name)
    return bad


def atomic_write(path, data: bytes):
    """Write one file through a temporary name in the same directory and rename it."""
    path = os.path.abspath(os.fspath(path))
    tmp = os.path.join(os.path.dirname(path), f"{_STAGING_PREFIX}{uuid.uuid4().hex}")
    try:
        _write_synced(tmp, data)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise OutputError(f"out: cannot write {path!r} ({exc.strerror or exc})") from None


def write_csv(out, name, rows, columns):
    """``rows`` (dicts) under ``columns`` (other keys left out) as ``out/name``."""
    import csv

    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, name), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def write_study_table(out, stem, rows, columns, lines) -> str:
    """A study's results: ``stem.csv`` (``rows`` under ``columns``, other keys left
    out) and ``stem.md`` (the Markdown ``lines``) in folder ``out``; returns the
    Markdown text."""
    write_csv(out, f"{stem}.csv", rows, columns)
    text = "\n".join(lines) + "\n"
    with open(os.path.join(out, f"{stem}.md"), "w") as fh:
        fh.write(text)
    return text


def study_arguments(description: str, argv=None, parts=None):
    """The command line every study shares: ``--quick`` (the test-sized run) and
    ``--out DIR`` (default ``results``); a study made of ``parts`` (names) also
    takes ``--only PART`` (repeatable; default: every part), so one part's tables
    can be rerun without the others'."""
    import argparse

    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true",
                    help="the test-sized run: every table, smaller runs (seconds to a minute)")
    ap.add_argument("--out", default="results", help="folder for the tables and figures "
                    "(results, the committed ones)")
    if parts:
        ap.add_argument("--only", action="append", choices=list(parts), metavar="PART",
                        help=f"run only this part ({', '.join(parts)}); repeatable")
    args = ap.parse_args(argv)
    if parts and not args.only:
        args.only = list(parts)
    return args


def save_figure(fig, out, name, dpi=120):
    """Lay out, write ``out/name`` and close a study's matplotlib figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(os.path.join(out, name), dpi=dpi)
    plt.close(fig)


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (studies write PNGs, no screen)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
