"""Fault injection (issue 27): `jaxvr fit` and `jaxvr run` stopped by SIGINT or SIGKILL at chosen
and at random moments (during a unit, during a checkpoint write, during the report), then the
same command again. The run resumes in the same directory; its tables equal an uninterrupted
run's apart from the timing columns, its fitted arrays equal bit for bit; no temporary file and
no lock is left behind; the exit code and `status.json` say what happened.

Each case is a few `jaxvr` processes (tens of seconds each on 2 cores, even with the shared
compile cache): opt-in, `-m slow`. The moments inside a write are hit exactly: the child runs
the CLI with `os.replace` wrapped to signal itself just before the named file is renamed into
place (its temporary file written, the rename not done), which is where a real kill hurts.
"""

import csv
import io
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

# the child: the CLI, with os.replace wrapped when $JAXVR_TEST_FAULT = "SIGNAL:TEXT:N" (signal
# this process just before the N-th rename onto a path containing TEXT)
CHILD = r"""
import os, signal, sys
spec = os.environ.get("JAXVR_TEST_FAULT")
if spec:
    name, text, n = spec.split(":")
    seen, real = [0], os.replace
    def replace(src, dst, *args, **kwargs):
        if text in os.fspath(dst):
            seen[0] += 1
            if seen[0] == int(n):
                os.kill(os.getpid(), getattr(signal, name))
        return real(src, dst, *args, **kwargs)
    os.replace = replace
from jaxvr.cli import main
sys.exit(main(sys.argv[1:]))
"""

FIT = ["fit", "--size", "8", "--image-size", "6", "--steps", "4", "--solver", "lm",
       "--solver", "adam", "--method", "post", "--tf-resolution", "4", "--views", "2",
       "--slices", "6", "--no-progress", "--set", "fit.checkpoint_every=1",
       "--set", "fit.validation_views=0"]

RENDER_CONFIG = """\
kind: render
name: faults
scene: {name: marschner_lobb, size: 8, image_size: 8, tf_resolution: 8}
render: {methods: [post, segment], n_slices: [4, 6, 8], reference_subpixels: 1, repeats: 1}
"""

TIMING = ("(s)", "s/step", "seconds", "time", "_s")  # timing columns: never compared


def _start(args, out: Path, fault: str | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    env.pop("JAXVR_TEST_FAULT", None)
    if fault:
        env["JAXVR_TEST_FAULT"] = fault
    return subprocess.Popen([sys.executable, "-c", CHILD, *args, "--out", str(out)],
                            cwd=out.parent, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _finish(proc: subprocess.Popen, timeout=600) -> tuple[int, str]:
    text, _ = proc.communicate(timeout=timeout)
    return proc.returncode, text


def _run_dir(out: Path) -> Path | None:
    dirs = [p for p in out.iterdir() if p.is_dir()] if out.exists() else []
    assert len(dirs) <= 1, dirs  # a resume never starts a second directory
    return dirs[0] if dirs else None


def _tables(run_dir: Path) -> dict:
    """Every table's rows without its timing columns."""
    out = {}
    for path in sorted((run_dir / "tables").glob("*.csv")):
        rows = list(csv.reader(io.StringIO(path.read_text())))
        keep = [i for i, col in enumerate(rows[0]) if not any(t in col for t in TIMING)]
        out[path.name] = [[row[i] for i in keep] for row in rows]
    return out


def _arrays(run_dir: Path) -> dict:
    return {p.name: np.load(p) for p in sorted((run_dir / "arrays").glob("*.npy"))}


def _leftovers(out: Path) -> list[str]:
    """Temporary files and locks (a killed process's lock file stays; its lock does not)."""
    from jaxvr._files import TEMPORARY_NAME

    return [str(p) for p in out.rglob("*")
            if TEMPORARY_NAME.fullmatch(p.name) or p.name == ".lock"]


def _status(run_dir: Path) -> dict:
    import json

    return json.loads((run_dir / "status.json").read_text())


@pytest.fixture(scope="module")
def baselines(tmp_path_factory):
    """The uninterrupted runs, each with its wall time (the range of the random moments)."""
    root = tmp_path_factory.mktemp("baseline")
    (root / "faults.yaml").write_text(RENDER_CONFIG)
    done = {}
    for name, args in (("fit", FIT), ("run", ["run", str(root / "faults.yaml"),
                                               "--no-progress"])):
        t0 = time.perf_counter()
        code, text = _finish(_start(args, root / name))
        assert code == 0, text
        d = _run_dir(root / name)
        done[name] = dict(args=args, seconds=time.perf_counter() - t0, tables=_tables(d),
                          arrays=_arrays(d), config=root / "faults.yaml")
    return done


def _check_resumed(base, out: Path, first_code: int, expect_state: str | None):
    d = _run_dir(out)
    if d is not None and expect_state is not None:
        assert _status(d)["state"] == expect_state, _status(d)
    code, text = _finish(_start(base["args"], out))  # the same command again
    assert code == 0, text
    d = _run_dir(out)
    st = _status(d)
    assert st["state"] == "complete", st
    if first_code == -signal.SIGKILL and st.get("attempts", 1) > 1:
        assert st.get("killed_attempts", 0) >= 1 and "was killed while running" in text, text
    assert _tables(d) == base["tables"]
    arrays = _arrays(d)
    assert arrays.keys() == base["arrays"].keys()
    for k, v in base["arrays"].items():
        np.testing.assert_array_equal(arrays[k], v, err_msg=k)
    assert _leftovers(out) == []


# (command, signal, where): just before the rename of a checkpoint (the second or third of the
# lm fit), of a unit's JSON, of a table (written by the kind after its units), of the report's
# metrics.json (the last step before "complete"); SIGINT: "interrupted" and exit 130, SIGKILL -9
CHOSEN = [("fit", "SIGKILL", "ckpt.npz:2"), ("fit", "SIGINT", "ckpt.npz:3"),
          ("fit", "SIGKILL", "units:2"), ("fit", "SIGINT", "tables:1"),
          ("fit", "SIGKILL", "metrics.json:1"), ("fit", "SIGINT", "metrics.json:1"),
          ("run", "SIGKILL", "units:2"), ("run", "SIGINT", "units:3"),
          ("run", "SIGKILL", "metrics.json:1"), ("run", "SIGINT", "metrics.json:1")]


@pytest.mark.parametrize(("command", "sig", "where"), CHOSEN,
                         ids=[f"{c}-{s}-{w.replace(':', '')}" for c, s, w in CHOSEN])
def test_a_fault_at_a_chosen_moment_resumes_to_the_uninterrupted_result(
        baselines, tmp_path, command, sig, where):
    base = baselines[command]
    out = tmp_path / "out"
    args = base["args"]
    if command == "run":
        shutil.copy(base["config"], tmp_path / "faults.yaml")
        args = ["run", str(tmp_path / "faults.yaml"), "--no-progress"]
        base = {**base, "args": args}
    code, text = _finish(_start(args, out, f"{sig}:{where}"))
    want = -signal.SIGKILL if sig == "SIGKILL" else 130
    assert code == want, (code, text)
    d = _run_dir(out)
    assert d is not None
    if sig == "SIGINT":
        assert _status(d)["state"] == "interrupted", _status(d)
        assert not (d / ".lock").exists()
    else:
        assert _status(d)["state"] == "running"  # the killed process could not say more
        from jaxvr._files import TEMPORARY_NAME

        assert [p for p in out.rglob("*") if TEMPORARY_NAME.fullmatch(p.name)], \
            "the kill left no partial file"
    _check_resumed(base, out, code, "interrupted" if sig == "SIGINT" else "running")


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("command", ["fit", "run"])
def test_a_fault_at_a_random_moment_resumes_to_the_uninterrupted_result(baselines, tmp_path,
                                                                        command, seed):
    base = baselines[command]
    rng = random.Random(f"{command}{seed}")
    sig = (signal.SIGINT, signal.SIGKILL)[seed % 2]
    args = base["args"]
    if command == "run":
        shutil.copy(base["config"], tmp_path / "faults.yaml")
        args = ["run", str(tmp_path / "faults.yaml"), "--no-progress"]
        base = {**base, "args": args}
    out = tmp_path / "out"
    proc = _start(args, out)
    time.sleep(rng.uniform(0.05, 0.7) * base["seconds"])
    proc.send_signal(sig)
    code, text = _finish(proc)
    # SIGINT: 130 from the CLI; -2 where it came before the CLI's handler (Python's imports);
    # 0 where the run had finished first
    allowed = {-signal.SIGKILL, 0} if sig == signal.SIGKILL else {130, -signal.SIGINT, 0}
    assert code in allowed, (code, text)
    d = _run_dir(out)
    if code == 0:  # too late: the run is complete, as the uninterrupted one
        assert _status(d)["state"] == "complete" and _tables(d) == base["tables"]
        assert _leftovers(out) == []
        return
    if sig == signal.SIGINT and code == 130 and d is not None:
        assert _status(d)["state"] == "interrupted", _status(d)
    _check_resumed(base, out, code, None)
