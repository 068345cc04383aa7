"""Writing files and reporting unreadable ones: the one place for these rules.

- `atomic_write`: every file jaxvr writes appears whole or not at all (a temporary name in the
  target directory, then `os.replace`).
- `write_json`: strict JSON (no NaN/Infinity), written atomically.
- `file_errors`: a reader's foreign or corrupt file becomes a `ValueError` naming the path.
- `import_extra`: an optional library's `ImportError` names the pip extra that installs it.

The lowest layer: only the standard library.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import json
import os
import re
import time
import traceback
import uuid
from collections.abc import Callable
from pathlib import Path

__all__ = ["EXTRAS", "TEMPORARY_NAME", "atomic_write", "file_errors", "import_extra",
           "remove_temporaries", "temporary_name", "write_json"]

PathLike = str | os.PathLike

# errors a reader passes on unchanged: the file is missing or unreachable, or a library is
PASS_THROUGH = (FileNotFoundError, IsADirectoryError, PermissionError, ImportError)
PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))

EXTRAS = {  # top-level module: (what pip installs it, jaxvr's extra)
    "pydicom": ("pydicom", "dicom"),
    "nrrd": ("pynrrd", "nrrd"),
    "SimpleITK": ("SimpleITK", "itk"),
    "vtkmodules": ("vtk", "vtk"),
}


def atomic_write(path: PathLike, write: Callable[[str], None]) -> Path:
    """Call `write(tmp)` with a temporary path in `path`'s directory, then `os.replace` it onto
    `path`, so a reader never sees a half-written file; on any error the temporary file is
    removed and an existing `path` is left as it was. Returns `path` as a `Path`.

    The temporary name ends in `path`'s suffix (for writers that pick a format by extension)
    and is not created beforehand, so the file gets the usual permissions. A missing directory
    raises `FileNotFoundError` naming it.
    """
    path = Path(os.fspath(path))
    directory, base = os.path.split(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"path: the directory {directory} of {path} does not exist")
    tmp = os.path.join(directory, temporary_name(base, path.suffix))
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, Exception) and tmp in str(err):  # name the user's path, not ours
            why = str(err).replace(tmp, "its temporary file")
            raise OSError(f"cannot write {path}: {type(err).__name__}: {why}") from err
        raise
    _sweep_orphans(directory, base, path.suffix, keep=tmp)
    return path


def temporary_name(base: str, suffix: str) -> str:
    """The name `atomic_write` gives the temporary file of `base`: `.<base>.<32 hex>.tmp<suffix>`
    (hidden; its suffix kept for writers that pick a format by extension)."""
    return f".{base}.{uuid.uuid4().hex}.tmp{suffix}"


# what `temporary_name` makes, and nothing a user is likely to own; group 1 is the base
TEMPORARY_NAME = re.compile(r"\.(.+)\.[0-9a-f]{32}\.tmp(\.[^.]+)?")


def remove_temporaries(directory: PathLike) -> int:
    """Remove every temporary file of `atomic_write` under `directory` (recursively), whatever
    its age, and return how many. Only for a caller that holds `directory` exclusively (a run
    directory under its lock): then no live writer owns one, and each is a killed writer's."""
    removed = 0
    for root, _, names in os.walk(directory):
        for name in names:
            if TEMPORARY_NAME.fullmatch(name):
                try:
                    os.unlink(os.path.join(root, name))
                    removed += 1
                except OSError:
                    pass
    return removed


# a temporary file older than this is an orphan of a writer that was killed (SIGKILL, power
# loss) before it could remove it; younger ones may be another live writer's
ORPHAN_SECONDS = 60.0


def _sweep_orphans(directory: str, base: str, suffix: str, keep: str) -> None:
    """Remove the temporary files of earlier writes of `base` in `directory` that are older than
    `ORPHAN_SECONDS` (best effort: a file that cannot be removed stays)."""
    now = time.time()
    try:
        names = os.listdir(directory)
    except OSError:
        return
    for name in names:
        full = os.path.join(directory, name)
        m = TEMPORARY_NAME.fullmatch(name)
        if m is None or m.group(1) != base or (m.group(2) or "") != suffix or full == keep:
            continue
        try:
            if now - os.stat(full).st_mtime > ORPHAN_SECONDS:
                os.unlink(full)
        except OSError:
            pass


def write_json(path: PathLike, doc) -> Path:
    """Write `doc` (JSON-ready: dicts, lists, strings, finite numbers) to `path` as JSON
    (indent 1, a final newline), atomically and synced to disk. NaN or Inf raise `ValueError`
    (JSON has no such numbers) before anything is written. Returns `path` as a `Path`."""
    try:
        text = json.dumps(doc, indent=1, allow_nan=False)
    except ValueError as err:
        raise ValueError(f"{path}: cannot save non-finite numbers (NaN or Inf) in JSON") from err

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())

    return atomic_write(path, write)


def _raised_in_jaxvr(err: BaseException) -> bool:
    """Whether the innermost frame of `err`'s traceback is a file of the jaxvr package (any
    subpackage)."""
    tb = traceback.extract_tb(err.__traceback__)
    if not tb:
        return False
    where = os.path.abspath(tb[-1].filename)
    try:
        return os.path.commonpath([where, PACKAGE_DIR]) == PACKAGE_DIR
    except ValueError:  # different drives
        return False


def file_errors(kind: str):
    """Decorate a reader: what its libraries raise on a file that is not a readable `kind`
    (a corrupt or foreign file) becomes a `ValueError` naming the path (the reader's first
    argument); missing files, permissions, missing libraries and jaxvr's own `ValueError`s
    (raised in any module of the package, naming the argument already) pass unchanged."""
    def wrap(read):
        arg = next(iter(inspect.signature(read).parameters))

        @functools.wraps(read)
        def reader(path, *args, **kwargs):
            try:
                return read(path, *args, **kwargs)
            except PASS_THROUGH:
                raise
            except Exception as err:
                if isinstance(err, ValueError) and _raised_in_jaxvr(err):
                    raise
                where = os.fspath(path) if isinstance(path, (str, os.PathLike)) else "the files"
                raise ValueError(f"{arg}: {where} is not a readable {kind} "
                                 f"({type(err).__name__}: {err})") from err
        return reader
    return wrap


def import_extra(module: str, *, purpose: str, note: str = ""):
    """Import `module` (`"SimpleITK"`, `"vtkmodules.vtkIOXML"`, ...) from an optional extra.

    Its top-level package picks the extra (`EXTRAS`); when it is missing the `ImportError`
    says `"{purpose} with {pip name}: pip install 'jaxvr[{extra}]' (or pip install {pip
    name})"`, followed by `note` in parentheses if given.
    """
    pip_name, extra = EXTRAS[module.partition(".")[0]]
    try:
        return importlib.import_module(module)
    except ImportError as e:
        tail = f" ({note})" if note else ""
        raise ImportError(f"{purpose} with {pip_name}: pip install 'jaxvr[{extra}]' "
                          f"(or pip install {pip_name}){tail}") from e
