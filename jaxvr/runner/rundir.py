"""Run directories: creation (never reused), locking, atomic writes, resumable work units.

Layout of one run directory (all paths relative, so the directory can be moved or served):

    config.yaml        the resolved config (every default filled in)
    environment.json   package versions, devices, Python, platform, git commit
    status.json        state (running / failed / interrupted / complete), config hash, unit
                       counts, times
    units/<id>.json    one finished work unit's result (written last: its presence = done)
    images/<name>.exr  linear premultiplied RGBA, float32, and .png (sRGB over white)
    arrays/<name>.npy  arrays that later units read back (reference images, ...)
    plots/<name>.png   matplotlib figures (Agg)
    tables/<name>.md   tables as Markdown and .csv
    metrics.json       everything the report shows, machine readable
    index.html         the report

Every file is written under a temporary name in its directory and moved into place
(`os.replace`), so a killed run leaves whole files or none. A unit whose JSON exists is never
recomputed; one that was interrupted (images but no JSON) is recomputed from scratch.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io as _io
import json
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxvr._files import atomic_write, remove_temporaries

__all__ = ["RunContext", "RunDirError", "Table", "atomic_write_bytes", "atomic_write_text",
           "STAMP", "create_run_dir", "find_resumable", "read_status", "run_dir_name",
           "run_dir_pattern"]

_UNIT_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+=-]*$")


class RunDirError(RuntimeError):
    """A run directory that cannot be created, resumed or locked."""


def atomic_write_bytes(path, data: bytes) -> None:
    """Write `data` to `path` atomically (temporary file + `os.replace`)."""
    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    atomic_write(path, write)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _json_default(x):
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _clean(x):
    """Non-finite floats as strings ("nan", "inf"), so the JSON is standard."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)) and not np.isfinite(x):
        return str(float(x))
    if isinstance(x, np.generic):
        return x.item()
    return x


def write_json(path, obj) -> None:
    atomic_write_text(path, json.dumps(_clean(obj), indent=1, default=_json_default) + "\n")


def read_json(path):
    return json.loads(Path(path).read_text())


def read_status(run_dir) -> dict:
    """`status.json` of a run directory ({} if missing)."""
    p = Path(run_dir) / "status.json"
    return read_json(p) if p.exists() else {}


# a run directory's name: `<name>-<YYYYmmdd-HHMMSS>-<hash>`, then `-2`, `-3`, ... where taken;
# `run_dir_name` builds it and `run_dir_pattern` matches it, both from `STAMP`
STAMP = "%Y%m%d-%H%M%S"
_STAMP_DIGITS = {"%Y": 4, "%m": 2, "%d": 2, "%H": 2, "%M": 2, "%S": 2}


def run_dir_name(name: str, stamp: str, config_hash: str, n: int = 1) -> str:
    """The `n`-th run directory name of `name` (made safe for a path) started at `stamp`."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-") or "run"
    return f"{safe}-{stamp}-{config_hash}" + ("" if n == 1 else f"-{n}")


def run_dir_pattern(config_hash: str) -> re.Pattern:
    """What `run_dir_name` gives for this hash, whatever the name, stamp and suffix."""
    stamp = re.escape(STAMP)
    for code, digits in _STAMP_DIGITS.items():
        stamp = stamp.replace(re.escape(code), rf"\d{{{digits}}}")
    return re.compile(rf".+-{stamp}-{re.escape(config_hash)}(-\d+)?")


def create_run_dir(workdir, name: str, config_hash: str) -> Path:
    """A new, empty run directory `<workdir>/<name>-<YYYYmmdd-HHMMSS>-<hash>` (a `-2`, `-3`, ...
    suffix if that exists). `os.mkdir` fails on an existing directory, so two runs never share
    one, even when started at the same second."""
    workdir = Path(workdir)
    if not workdir.exists():
        workdir.mkdir(parents=True)
        # a fresh workdir (runs/ by default) keeps itself out of git
        atomic_write_text(workdir / ".gitignore", "# created by jaxvr run\n*\n")
    stamp = _dt.datetime.now().strftime(STAMP)
    for i in range(1, 1000):
        path = workdir / run_dir_name(name, stamp, config_hash, i)
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise RunDirError(f"could not create a new run directory under {workdir}")


def find_resumable(workdir, config_hash: str) -> Path | None:
    """The newest unfinished run directory in `workdir` for the config with this hash: one whose
    status says so, or one of `create_run_dir`'s names for this hash that has no status yet (a
    run killed while setting its directory up, which the caller sets up again)."""
    workdir = Path(workdir)
    if not workdir.is_dir():
        return None
    found = []
    ours = run_dir_pattern(config_hash)
    for d in workdir.iterdir():
        try:
            st = read_status(d) if d.is_dir() else {}
        except (OSError, ValueError):  # not a run of ours (or a torn file): not resumable
            continue
        unset = not st and d.is_dir() and ours.fullmatch(d.name) is not None
        if unset or (st.get("config_hash") == config_hash and st.get("state") != "complete"):
            found.append((d.stat().st_mtime, d))
    return max(found)[1] if found else None


class RunLock:
    """`<run>/.lock`: an exclusive `fcntl.flock` on the file, which holds the owner's pid (for
    the message another process gets). The kernel drops the lock when its process dies, so a
    killed run's lock is never stale; a lock whose file was replaced or removed between our
    open and our lock is retried, and only the owner removes the file (under its lock)."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / ".lock"
        self.fd = None
        self.removed_temporaries = 0

    def __enter__(self):
        import fcntl

        for _ in range(100):
            fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                try:
                    pid = int(os.pread(fd, 32, 0).decode().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                os.close(fd)
                who = f"process {pid}" if pid else "another process"
                raise RunDirError(f"{self.path.parent} is in use by {who} (wait for it, or "
                                  "start a separate run with `jaxvr run --new`)") from None
            try:  # the owner before us may have removed the file after our open: retry
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
            self.fd = fd
            # ours alone now: a temporary file left here is a killed writer's, whatever its age
            self.removed_temporaries = remove_temporaries(self.path.parent)
            return self
        raise RunDirError(f"could not lock {self.path.parent}")

    def __exit__(self, *exc):
        try:
            self.path.unlink(missing_ok=True)  # ours: we hold the lock on this file
        finally:
            os.close(self.fd)  # releases the lock
            self.fd = None


class Table:
    """A result table: `columns` (names), `rows` (lists of values), `title`, and how each value
    is shown (`fmt`: a format spec per column, default `.3g` for floats)."""

    def __init__(self, name: str, title: str, columns, rows, *, fmt=None, note: str = ""):
        self.name, self.title, self.note = name, title, note
        self.columns = list(columns)
        self.rows = [list(r) for r in rows]
        self.fmt = dict(fmt or {})

    def cell(self, col: str, v) -> str:
        if v is None:
            return "-"
        if isinstance(v, str):
            return v
        if isinstance(v, (bool, np.bool_)):
            return "yes" if v else "no"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        f = float(v)
        if not np.isfinite(f):
            return str(f)
        return format(f, self.fmt.get(col, ".3g"))

    def markdown(self) -> str:
        def esc(text: str) -> str:
            return text.replace("|", "\\|")
        head = "| " + " | ".join(esc(c) for c in self.columns) + " |"
        sep = "|" + "|".join("---" for _ in self.columns) + "|"
        body = ["| " + " | ".join(esc(self.cell(c, v))
                                  for c, v in zip(self.columns, r, strict=True))
                + " |" for r in self.rows]
        return "\n".join([head, sep, *body]) + "\n"

    def csv(self) -> str:
        buf = _io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.columns)
        for r in self.rows:
            w.writerow(["" if v is None else v for v in r])
        return buf.getvalue()

    def to_json(self) -> dict:
        return {"name": self.name, "title": self.title, "note": self.note,
                "columns": self.columns, "rows": self.rows,
                "markdown": self.markdown()}


class RunContext:
    """What an experiment kind sees of its run directory: resumable units and output writers.

    `unit(uid, fn)` runs `fn()` once per run directory: `fn` returns a JSON-able `dict`, with
    optional `"_images"` (name -> RGBA `(H, W, 4)`) and `"_arrays"` (name -> array) entries that
    are saved as files (EXR + PNG, `.npy`) before the result is committed. `computed` and
    `reused` count units.
    """

    def __init__(self, run_dir: Path, *, progress: bool | None = None):
        self.dir = Path(run_dir)
        for sub in ("units", "images", "arrays", "plots", "tables"):
            (self.dir / sub).mkdir(exist_ok=True)
        self.computed = 0
        self.reused = 0
        self.progress = progress
        self.notes: list[str] = []
        self.image_groups: list[dict] = []
        self.plots: list[dict] = []
        self.tables: list[Table] = []
        self.headline: list[str] = []
        self.summary: dict[str, Any] = {}

    # ---------------------------------------------------------------- units
    def unit_path(self, uid: str) -> Path:
        if not _UNIT_ID.match(uid):
            raise ValueError(f"unit id {uid!r}: use letters, digits and _ . + = -")
        return self.dir / "units" / f"{uid}.json"

    def has_unit(self, uid: str) -> bool:
        return self.unit_path(uid).exists()

    def unit(self, uid: str, fn: Callable[[], dict]) -> dict:
        """The result of unit `uid`: read back if finished, else computed by `fn()` and
        committed atomically (files first, the unit's JSON last)."""
        path = self.unit_path(uid)
        if path.exists():
            self.reused += 1
            return read_json(path)
        t0 = time.perf_counter()
        result = dict(fn())
        images = result.pop("_images", {}) or {}
        arrays = result.pop("_arrays", {}) or {}
        for name, img in images.items():
            self.save_image(name, img)
        for name, arr in arrays.items():
            self.save_array(name, arr)
        result.setdefault("images", sorted(images))
        result["unit_seconds"] = time.perf_counter() - t0
        write_json(path, result)
        self.computed += 1
        # Units compile programs of their own: free them. XLA's CPU backend maps memory regions
        # per compiled program up to Linux's per-process limit (docs/tuning.md).
        jax.clear_caches()
        return result

    def map_units(self, items, desc: str):
        """`[self.unit(uid, fn) for uid, fn in items]` with a tqdm progress bar."""
        from tqdm.auto import tqdm

        items = list(items)
        out = []
        # progress None: a bar only on a terminal (tqdm's disable=None)
        disable = None if self.progress is None else not self.progress
        with tqdm(items, desc=desc, unit="unit", disable=disable, leave=False) as bar:
            for uid, fn in bar:
                bar.set_postfix_str(uid[-40:], refresh=False)
                out.append(self.unit(uid, fn))
        return out

    # ---------------------------------------------------------------- files
    def save_image(self, name: str, rgba, *, background=(1.0, 1.0, 1.0)) -> None:
        import jaxvr.io

        arr = np.asarray(rgba, np.float32)
        jaxvr.io.write_exr(self.dir / "images" / f"{name}.exr", arr)
        finite = np.where(np.isfinite(arr), arr, 0.0)
        jaxvr.io.write_png(self.dir / "images" / f"{name}.png", np.clip(finite, 0.0, 1.0),
                           background=background)

    def save_array(self, name: str, arr) -> None:
        def write(tmp):
            with open(tmp, "wb") as f:
                np.save(f, np.asarray(arr))
        atomic_write(self.dir / "arrays" / f"{name}.npy", write)

    def load_array(self, name: str) -> np.ndarray:
        return np.load(self.dir / "arrays" / f"{name}.npy")

    def save_plot(self, name: str, fig, *, title: str = "", caption: str = "") -> None:
        """Save a `matplotlib.figure.Figure` (built without pyplot: Agg canvas) as a PNG."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        FigureCanvasAgg(fig)
        buf = _io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        atomic_write_bytes(self.dir / "plots" / f"{name}.png", buf.getvalue())
        self.plots.append({"src": f"plots/{name}.png", "title": title or name,
                           "caption": caption})

    def add_table(self, table: Table, *, headline: bool = False) -> None:
        atomic_write_text(self.dir / "tables" / f"{table.name}.md",
                          f"### {table.title}\n\n{table.markdown()}"
                          + (f"\n{table.note}\n" if table.note else ""))
        atomic_write_text(self.dir / "tables" / f"{table.name}.csv", table.csv())
        self.tables.append(table)
        if headline:
            self.headline.append(table.name)

    def add_images(self, title: str, items) -> None:
        """A row of images in the report: `items` are `(name, caption)` of saved images."""
        self.image_groups.append({"title": title, "items": [
            {"src": f"images/{n}.png", "exr": f"images/{n}.exr", "caption": c}
            for n, c in items]})

    def note(self, text: str) -> None:
        self.notes.append(text)
