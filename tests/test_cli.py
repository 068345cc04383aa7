"""The `jaxvr` command line: run (end to end, the quickstart), errors, resume, info; and the
report rendering in a real (headless) browser."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from jaxvr import cli, runner

ROOT = Path(__file__).parents[1]
QUICK_SMALL = ["--set", "scene.size=10", "--set", "scene.image_size=10",
               "--set", "scene.tf_resolution=8", "--set", "fit.tf_resolution=4",
               "--set", "fit.n_slices=6", "--set", "fit.n_views=2", "--set", "fit.max_steps=2",
               "--set", "fit.cg_steps=2"]


def jaxvr_cmd(*args, cwd=ROOT, timeout=600):
    """The installed console script (fall back to `python -m jaxvr.cli`)."""
    exe = shutil.which("jaxvr", path=os.path.dirname(sys.executable)) or shutil.which("jaxvr")
    cmd = [exe] if exe else [sys.executable, "-m", "jaxvr.cli"]
    return subprocess.run([*cmd, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def quickstart(tmp_path_factory):
    """`jaxvr run configs/quickstart.yaml` (small) as a user runs it: (completed process,
    run directory)."""
    out = tmp_path_factory.mktemp("quick")
    proc = jaxvr_cmd("run", "configs/quickstart.yaml", "--out", str(out), *QUICK_SMALL)
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = re.search(r"^report: (.*index\.html)$", proc.stdout, re.M)
    assert m, proc.stdout
    return proc, Path(m.group(1)).parent


def test_quickstart_runs_end_to_end(quickstart):
    proc, d = quickstart
    assert (d / "index.html").is_file()
    assert runner.read_status(d)["state"] == "complete"
    assert "units computed" in proc.stdout
    cfg = runner.load_config(d / "config.yaml")
    assert cfg.kind == "fit" and cfg.name == "quickstart" and cfg.scene.size == 10
    metrics = runner.read_json(d / "metrics.json")
    (table,) = [t for t in metrics["tables"] if t["name"] == "fit"]
    (row,) = table["rows"]
    assert row[0] == "lm" and row[3] == 2  # solver, steps
    assert (d / "arrays" / "fit.lm.ckpt.npz").is_file()


def test_run_errors_exit_2_with_the_message(tmp_path, capsys):
    assert cli.main(["run", "configs/quickstart.yaml", "--out", str(tmp_path), "--set",
                     "scene.size=2"]) == 2
    assert capsys.readouterr().err == "error: scene.size: expected int >= 4, got 2\n"
    assert cli.main(["run", "--out", str(tmp_path)]) == 2
    assert "give CONFIG" in capsys.readouterr().err
    assert cli.main(["run", "configs/quickstart.yaml", "--resume", str(tmp_path)]) == 2
    assert "--resume RUN_DIR takes no CONFIG" in capsys.readouterr().err
    assert cli.main(["run", "--resume", str(tmp_path)]) == 2
    assert "is not a jaxvr run directory" in capsys.readouterr().err
    assert cli.main(["run", str(tmp_path / "nope.yaml")]) == 2
    assert "cannot read config" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was created
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for argv in (["run", "configs/quickstart.yaml", "--out", str(a_file)],
                 ["fit", "--out", str(a_file / "sub")], ["render", "--out", str(a_file)]):
        assert cli.main(argv) == 2, argv
        assert capsys.readouterr().err == f"error: --out {argv[-1]}: {a_file} is a file, " \
                                          "not a directory\n"
    assert cli.main(["render", "--slices", "0"]) == 2
    assert capsys.readouterr().err == "error: --slices must be >= 2, got 0\n"


def test_resume_of_a_complete_run_reports_it(quickstart, capsys):
    _, d = quickstart
    before = {p: p.stat().st_mtime_ns for p in d.rglob("*")}
    assert cli.main(["run", "--resume", str(d)]) == 0
    out = capsys.readouterr().out
    assert f"report: {d / 'index.html'}" in out
    assert "was complete already: nothing computed" in out  # not the counts of before
    assert {p: p.stat().st_mtime_ns for p in d.rglob("*")} == before


def test_fit_command_is_a_thin_wrapper(tmp_path, capsys):
    assert cli.main(["fit", "--steps", "0", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == "error: fit.max_steps: expected int >= 1, got 0 " \
                                      "(from --steps)\n"
    with pytest.raises(SystemExit) as exit_:  # argparse lists the choices (SOLVERS)
        cli.main(["fit", "--solver", "lm", "--solver", "newton", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "argument --solver: invalid choice: 'newton' (choose from 'lm'," in err


def test_info_lists_versions_and_devices(capsys):
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^jax\s+\d", out, re.M) and "devices" in out


_PROBE = """<script>
window.addEventListener("load", function () {
  var imgs = document.querySelectorAll("img"), out = [];
  for (var i = 0; i < imgs.length; i++)
    out.push(imgs[i].getAttribute("src") + " " + imgs[i].naturalWidth + " " + imgs[i].complete);
  var pre = document.createElement("pre");
  pre.id = "probe"; pre.textContent = out.join("\\n");
  document.body.appendChild(pre);
});
</script>"""


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    if os.geteuid() == 0 and shutil.which("apt-get"):
        subprocess.run(["apt-get", "update", "-qq"], capture_output=True, timeout=600)
        subprocess.run(["apt-get", "install", "-y", "-qq", "--no-install-recommends",
                        "chromium"], capture_output=True, timeout=900)
        return shutil.which("chromium")
    return None


def test_index_html_renders_in_a_real_browser(quickstart, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium is not installed and cannot be installed here (needs root and "
                    "apt-get: apt-get install -y --no-install-recommends chromium)")
    _, d = quickstart
    page = (d / "index.html").read_text()
    n_img = page.count("<img ")
    assert n_img >= 9  # 3 plots, 2 targets, 2 fitted views, held-out target and fit
    # a copy of the page (outside the run directory) that records what each <img> loaded
    probe = page.replace("<head>", f'<head><base href="{d.as_uri()}/">', 1)
    probe = probe.replace("</body>", _PROBE + "</body>")
    (tmp_path / "probe.html").write_text(probe)
    proc = subprocess.run(
        [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run",
         f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000",
         "--dump-dom", (tmp_path / "probe.html").as_uri()],
        capture_output=True, text=True, timeout=120)
    m = re.search(r'<pre id="probe">(.*?)</pre>', proc.stdout, re.S)
    assert m, (proc.stdout[-2000:], proc.stderr[-2000:])
    rows = [line.split() for line in m.group(1).strip().splitlines()]
    assert len(rows) == n_img
    for src, width, complete in rows:
        assert complete == "true" and int(width) > 0, f"{src} did not load"
        assert (d / src).is_file()
