"""jaxvr.runner: the config schema and its errors, run directories, resuming, the kinds."""

import ctypes.util
import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
from dataclasses import FrozenInstanceError
from pathlib import Path

import numpy as np
import pytest
import yaml

import jaxvr
from jaxvr import runner
from jaxvr.runner import ConfigError, RunDirError
from jaxvr.runner.config import apply_overrides, parse_config

TINY_RENDER = {
    "kind": "render",
    "name": "tiny",
    "scene": {"name": "marschner_lobb", "size": 8, "image_size": 8, "tf_resolution": 8},
    "render": {"methods": ["post", "segment"], "n_slices": [4, 6], "reference_subpixels": 1,
               "repeats": 1},
}


def tree_digest(d: Path) -> dict:
    """Every file under `d` -> sha256 of its bytes."""
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------- config errors

@pytest.mark.parametrize("data, overrides, message", [
    # unknown key (with a suggestion)
    ({"kind": "render", "render": {"nslices": 8}}, (),
     "render.nslices: unknown key (known: formulas, lookups, methods, n_slices, "
     "reference_subpixels, repeats); did you mean 'n_slices'?"),
    # wrong type
    ({"kind": "render", "scene": {"size": "big"}}, (),
     "scene.size: expected int >= 4, got 'big'"),
    # a bool is not an int
    ({"kind": "render", "render": {"repeats": True}}, (),
     "render.repeats: expected int >= 1, got True"),
    # out of range (scalar for a list key)
    ({"kind": "render", "render": {"n_slices": 0}}, (),
     "render.n_slices: expected int >= 2, got 0"),
    # out of range, one list element
    ({"kind": "render", "render": {"n_slices": [8, 1]}}, (),
     "render.n_slices[1]: expected int >= 2, got 1"),
    # not one of the choices
    ({"kind": "render", "render": {"methods": ["post", "ray"]}}, (),
     "render.methods[1]: expected one of 'post', 'segment', 'frustum', got 'ray'"),
    ({"kind": "rendr"}, (),
     "kind: expected one of 'render', 'time_vs_error', 'stability', 'gradcheck', 'fit', "
     "'paper_fig5', 'paper_fig6', 'paper_table1', got 'rendr'"),
    # float range, and a non-numeric string for a float
    ({"kind": "stability", "stability": {"eps": [1e-3, 2.0]}}, (),
     "stability.eps[1]: expected float >= 0 and <= 1, got 2.0"),
    ({"kind": "stability", "stability": {"fd_step": "tiny"}}, (),
     "stability.fd_step: expected float > 0, got 'tiny'"),
    # an empty list where one is needed
    ({"kind": "render", "render": {"methods": []}}, (),
     "render.methods: expected a non-empty list of one of 'post', 'segment', 'frustum', got []"),
    # a section where a mapping is expected
    ({"kind": "render", "scene": 3}, (), "scene: expected a mapping (SceneConfig), got 3"),
    # nested list of sections
    ({"kind": "time_vs_error", "time_vs_error": {"scenes": [{"name": "marschner_lobb"},
                                                            {"nme": "x"}]}}, (),
     "time_vs_error.scenes[1].nme: unknown key (known: downsample, dtype, image_size, name, "
     "size, tf_resolution); did you mean 'name'?"),
    # missing kind
    ({"name": "x"}, (), "kind: missing required key (one of render, time_vs_error, stability, "
                        "gradcheck, fit, paper_fig5, paper_fig6, paper_table1)"),
    # the section of another kind
    ({"kind": "render", "gradcheck": {"directions": 2}}, (),
     "gradcheck: section for kind 'gradcheck', but kind is 'render'"),
    # cross-key checks
    ({"kind": "stability", "stability": {"decade_lo": 3, "decade_hi": 2}}, (),
     "stability.decade_hi: expected int > decade_lo (3), got 2"),
    ({"kind": "time_vs_error", "time_vs_error": {"tf_resolutions": [48]}}, (),
     "time_vs_error.tf_resolutions[0]: expected a divisor of time_vs_error.scenes[0]."
     "tf_resolution (256), got 48"),
    # the same errors through --set
    ({"kind": "render"}, ("render.n_slices=0",), "render.n_slices: expected int >= 2, got 0"),
    ({"kind": "render"}, ("scene.szie=8",),
     "scene.szie: unknown key (known: downsample, dtype, image_size, name, size, "
     "tf_resolution); did you mean 'size'?"),
    # malformed --set
    ({"kind": "render"}, ("render.n_slices",), "--set 'render.n_slices': expected key.path=value"),
    ({"kind": "render"}, ("render..x=1",), "--set 'render..x=1': expected key.path=value"),
    ({"kind": "render", "scene": {"size": 8}}, ("scene.size.x=1",),
     "scene.size: expected a mapping to set 'x' in, got 8"),
    ({"kind": "time_vs_error", "time_vs_error": {"scenes": [{"name": "two_field"}]}},
     ("time_vs_error.scenes.3.size=8",),
     "time_vs_error.scenes.3: expected an index below 1 into the list, got '3'"),
    ({"kind": "render"}, ("render.n_slices=[8",),
     None),  # invalid YAML: message starts with the key, checked below
    # the top level must be a mapping
    ([1, 2], (), "a config must be a mapping, got [1, 2]"),
    # a sweep's values are distinct; some method goes with some formula
    ({"kind": "render", "render": {"n_slices": [4, 8, 4]}}, (),
     "render.n_slices[2]: expected distinct values, got 4 twice"),
    ({"kind": "render", "render": {"methods": ["frustum"], "formulas": ["exact"]}}, (),
     "render.formulas: expected a formula that goes with one of the methods ['frustum'] "
     "('exact' is segment only, with linear lookups), got ['exact']"),
    ({"kind": "paper_fig6", "paper_fig6": {"texture_direction": [0, 0, 0]}}, (),
     "paper_fig6.texture_direction: expected a non-zero direction, got [0.0, 0.0, 0.0]"),
])
def test_config_error_messages(data, overrides, message):
    with pytest.raises(ConfigError) as err:
        parse_config(apply_overrides(data, overrides) if isinstance(data, dict) else data)
    if message is None:
        assert str(err.value).startswith("render.n_slices: --set value '[8' is not valid YAML")
    else:
        assert str(err.value) == message


def test_config_file_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"^cannot read config .*missing.yaml: No such file"):
        runner.load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: render\nscene: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml is not valid YAML at line 3, column 1: "
                                          r"expected ',' or ']'"):
        runner.load_config(bad)
    dup = tmp_path / "dup.yaml"  # YAML itself would keep the last one, silently
    dup.write_text("kind: fit\nkind: render\n")
    with pytest.raises(ConfigError, match=r"at line 2, column 1: duplicate key 'kind'$"):
        runner.load_config(dup)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"kind: fit\n\xff\xfe\n")
    with pytest.raises(ConfigError, match=r"binary.yaml is not a UTF-8 text file"):
        runner.load_config(binary)


def test_a_torn_status_file_in_the_workdir_is_not_resumable(tmp_path):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "status.json").write_text("{trunc")
    from jaxvr.runner.rundir import find_resumable

    assert find_resumable(tmp_path, "abc") is None


def test_config_is_frozen_typed_and_round_trips(tmp_path):
    cfg = parse_config(apply_overrides({"kind": "stability"},
                                       ["stability.eps=1e-3", "stability.table_sizes=64"]))
    assert cfg.stability.eps == (1e-3,)  # YAML 1.1 reads 1e-3 as a string: accepted as float
    assert cfg.stability.table_sizes == (64,)  # a scalar for a list
    with pytest.raises(FrozenInstanceError):
        cfg.kind = "render"
    for kind in runner.KINDS:
        c = parse_config({"kind": kind})
        p = tmp_path / f"{kind}.yaml"
        p.write_text(runner.to_yaml(c))
        assert runner.load_config(p) == c
        assert runner.config_hash(runner.load_config(p)) == runner.config_hash(c)


@pytest.mark.parametrize("path", sorted(Path(__file__).parents[1].glob("configs/*.yaml")),
                         ids=lambda p: p.name)
def test_shipped_configs_are_valid(path):
    cfg = runner.load_config(path)
    assert cfg.kind in runner.KINDS


# ------------------------------------------------------------------------------- run dirs

def test_run_dirs_are_never_reused(tmp_path):
    a = runner.rundir.create_run_dir(tmp_path, "x", "abcd1234")
    b = runner.rundir.create_run_dir(tmp_path, "x", "abcd1234")
    assert a != b and a.is_dir() and b.is_dir()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A complete tiny render run: (workdir, run_dir, digest of its files)."""
    work = tmp_path_factory.mktemp("runs")
    cfg = parse_config(TINY_RENDER)
    d = runner.run(cfg, work, progress=False)
    return work, d, tree_digest(d)


def test_run_writes_everything(tiny_run):
    _, d, _ = tiny_run
    for f in ("config.yaml", "environment.json", "status.json", "metrics.json", "index.html",
              "images/reference.exr", "images/reference.png", "plots/side_by_side.png",
              "plots/convergence.png", "tables/render_errors.md", "tables/render_errors.csv",
              "units/reference.json", "units/post.none.linear.s4.json"):
        assert (d / f).is_file(), f
    st = runner.read_status(d)
    assert st["state"] == "complete" and st["units_computed"] == 5 and st["units_reused"] == 0
    assert runner.load_config(d / "config.yaml") == parse_config(TINY_RENDER)
    env = runner.read_json(d / "environment.json")
    assert env["packages"]["jax"] == jax_version() and env["devices"]
    metrics = runner.read_json(d / "metrics.json")
    (table,) = metrics["tables"]
    assert [r[:4] for r in table["rows"]] == [
        ["post", "-", "linear", 4], ["post", "-", "linear", 6],
        ["segment", "kraus", "linear", 4], ["segment", "kraus", "linear", 6]]
    assert all(np.isfinite(r[4]) and r[4] < 0.5 for r in table["rows"])
    img = jaxvr.io.read_exr(d / "images" / "segment.kraus.linear.s6.exr")
    assert img.shape == (8, 8, 4) and img.dtype == np.float32
    assert not list(d.rglob("*.tmp")) and not (d / ".lock").exists()


def jax_version():
    import importlib.metadata
    return importlib.metadata.version("jax")


def test_a_complete_run_is_never_written_again(tiny_run):
    work, d, digest = tiny_run
    # the same config again: a new directory, the old one untouched
    d2 = runner.run(parse_config(TINY_RENDER), work, progress=False)
    assert d2 != d and runner.read_status(d2)["state"] == "complete"
    assert tree_digest(d) == digest
    # resuming a complete run changes nothing
    assert runner.resume(d) == d
    assert tree_digest(d) == digest
    with pytest.raises(RunDirError, match="is complete; it is never written again"):
        runner._execute(d, parse_config(TINY_RENDER), progress=False)
    assert tree_digest(d) == digest


def test_a_killed_run_resumes_without_recomputing(tmp_path, monkeypatch):
    from jaxvr.runner.kinds import render as render_kind

    real = render_kind.timed
    calls = []

    def dying(fn, repeats):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt("simulated kill")
        return real(fn, repeats)

    monkeypatch.setattr(render_kind, "timed", dying)
    cfg = parse_config(TINY_RENDER)
    with pytest.raises(KeyboardInterrupt):
        runner.run(cfg, tmp_path, progress=False)
    (d,) = tmp_path.iterdir()
    st = runner.read_status(d)
    assert st["state"] == "interrupted" and "simulated kill" in st["error"]  # Ctrl-C
    assert st["units_computed"] == 3  # reference + 2 variants
    done = sorted(p.name for p in (d / "units").iterdir())
    assert done == ["post.none.linear.s4.json", "post.none.linear.s6.json", "reference.json"]
    before = {n: (d / "units" / n).read_bytes() for n in done}
    assert not (d / ".lock").exists() and (d / "index.html").exists()

    calls.clear()
    monkeypatch.setattr(render_kind, "timed", lambda fn, r: (calls.append(1), real(fn, r))[1])
    # re-running the same config with the same workdir picks the unfinished run up
    assert runner.run(cfg, tmp_path, progress=False) == d
    st = runner.read_status(d)
    assert st["state"] == "complete" and st["attempts"] == 2
    assert st["units_computed"] == 2 and st["units_reused"] == 3 and len(calls) == 2
    assert {n: (d / "units" / n).read_bytes() for n in done} == before
    assert len(list(tmp_path.iterdir())) == 1


def test_resume_by_directory_and_the_lock(tmp_path, monkeypatch):
    from jaxvr.runner.kinds import render as render_kind

    def boom(fn, repeats):
        raise RuntimeError("boom")

    monkeypatch.setattr(render_kind, "timed", boom)
    cfg = parse_config({**TINY_RENDER, "render": {**TINY_RENDER["render"], "n_slices": [4]}})
    with pytest.raises(RuntimeError, match="boom"):
        runner.run(cfg, tmp_path, progress=False)
    (d,) = tmp_path.iterdir()
    monkeypatch.undo()
    # a live process holds the lock: refused
    hold = ("import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_CREAT | os.O_RDWR); "
            "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, str(os.getpid()).encode()); "
            "print('locked', flush=True); time.sleep(30)")
    sleeper = subprocess.Popen([sys.executable, "-c", hold, str(d / ".lock")],
                               stdout=subprocess.PIPE, text=True)
    try:
        assert sleeper.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirError, match=f"is in use by process {sleeper.pid}"):
            runner.resume(d, progress=False)
    finally:
        sleeper.kill()
        sleeper.wait()
        sleeper.stdout.close()
    # its owner is dead now (a killed run): the lock is taken over
    assert runner.resume(d, progress=False) == d
    assert runner.read_status(d)["state"] == "complete"
    # a directory that is not a run
    with pytest.raises(RunDirError, match="is not a jaxvr run directory"):
        runner.resume(tmp_path)
    # an edited config is refused
    os.chmod(d / "config.yaml", 0o644)
    cfg_text = (d / "config.yaml").read_text().replace("repeats: 1", "repeats: 2")
    (d / "config.yaml").write_text(cfg_text)
    with pytest.raises(RunDirError, match="does not match the hash in status.json"):
        runner.resume(d)


def test_index_html_links_only_existing_relative_files(tiny_run):
    import re

    _, d, _ = tiny_run
    page = (d / "index.html").read_text()
    links = re.findall(r'(?:src|href)="?([^" >]+)', page)
    assert links
    for link in links:
        assert not link.startswith(("/", "http:", "https:", "file:")), link
        assert (d / link).is_file(), link


def test_yaml_of_a_run_is_safe_load_able(tiny_run):
    _, d, _ = tiny_run
    assert yaml.safe_load((d / "config.yaml").read_text())["kind"] == "render"


# ------------------------------------------------------------------------------- the kinds

def _metrics_table(d, name):
    (t,) = [t for t in runner.read_json(d / "metrics.json")["tables"] if t["name"] == name]
    return t


def test_time_vs_error_tiny(tmp_path):
    cfg = parse_config({"kind": "time_vs_error", "time_vs_error": {
        "scenes": [{"name": "marschner_lobb", "size": 8, "image_size": 8, "tf_resolution": 8}],
        "methods": ["post", "segment"], "formulas": ["kraus"], "n_slices": [4, 8],
        "tf_resolutions": [8], "reference_subpixels": 1,
        "peers": ["plain_jax", "volpack", "vtk"], "error_levels": [1.0, 1e-9], "repeats": 1}})
    d = runner.run(cfg, tmp_path, progress=False)
    t = _metrics_table(d, "marschner_lobb.time_to_error")
    volpack = os.path.exists("/usr/include/volpack.h") and shutil.which("gcc") is not None
    vtk = importlib.util.find_spec("vtk") is not None and (
        ctypes.util.find_library("OSMesa") is not None
        or os.environ.get("VTK_DEFAULT_OPENGL_WINDOW") == "vtkEGLRenderWindow")
    expected = ["post", "segment kraus", "plain_jax"] + (["volpack"] if volpack else []) \
        + (["vtk_fixed_point", "vtk_gpu"] if vtk else [])
    assert [r[0] for r in t["rows"]] == expected
    for r in t["rows"]:
        assert r[2] is not None and r[2] > 0  # everyone reaches RMSE 1 ...
        assert r[5] is None  # ... nobody 1e-9
    (plain,) = [r for r in t["rows"] if r[0] == "plain_jax"]
    assert plain[3] == 1.0  # the ratio to itself
    assert (d / "plots" / "marschner_lobb.pareto.png").is_file()
    assert len(_metrics_table(d, "all_variants")["rows"]) == 2 * len(expected)
    notes = runner.read_json(d / "metrics.json")["notes"]
    assert vtk or any(n.startswith("peer vtk_gpu skipped") for n in notes)


@pytest.mark.slow  # ~23 s; the kind's view-aligned rows and bounded skips stay in the default run
def test_time_vs_error_object_slicing_rows(tmp_path):
    """`slicings: [view, object]` adds one family per oversampling factor, each measured."""
    cfg = parse_config({"kind": "time_vs_error", "time_vs_error": {
        "scenes": [{"name": "marschner_lobb", "size": 8, "image_size": 8, "tf_resolution": 8}],
        "methods": ["segment"], "formulas": ["kraus"], "n_slices": [4, 8],
        "tf_resolutions": [8], "reference_subpixels": 1, "peers": [],
        "slicings": ["view", "object"], "oversample": [1, 2],
        "error_levels": [1.0], "repeats": 1}})
    d = runner.run(cfg, tmp_path, progress=False)
    rows = _metrics_table(d, "marschner_lobb.time_to_error")["rows"]
    assert [r[0] for r in rows] == ["segment kraus", "segment kraus [object m1]",
                                    "segment kraus [object m2]"]
    assert all(r[1] < 0.2 and r[2] > 0 for r in rows), rows


def test_time_vs_error_sweeps_the_bounded_skips(tmp_path, monkeypatch):
    """`empty_tolerances` and `early_terminations` add one family per nonzero combination, each
    rendered with its values."""
    seen = []
    real = jaxvr.render

    def spy(*args, **kw):
        seen.append((kw.get("empty_tolerance", 0.0), kw.get("early_termination", 0.0)))
        return real(*args, **kw)

    monkeypatch.setattr(jaxvr, "render", spy)
    cfg = parse_config({"kind": "time_vs_error", "time_vs_error": {
        "scenes": [{"name": "marschner_lobb", "size": 8, "image_size": 8, "tf_resolution": 8}],
        "methods": ["post"], "n_slices": [8], "tf_resolutions": [8],
        "reference_subpixels": 1, "peers": [], "empty_tolerances": [0.0, 0.4],
        "early_terminations": [0.0, 0.1], "error_levels": [1.0], "repeats": 1}})
    d = runner.run(cfg, tmp_path, progress=False)
    rows = _metrics_table(d, "all_variants")["rows"]
    assert [r[1] for r in rows] == ["post", "post stop@0.1", "post empty<=0.4",
                                    "post empty<=0.4 stop@0.1"]
    assert set(seen) == {(0.0, 0.0), (0.0, 0.1), (0.4, 0.0), (0.4, 0.1)}
    uid = "marschner_lobb.post.none.linear.empty0.4.stop0.1.r8.s8"
    unit = runner.read_json(d / "units" / f"{uid}.json")
    assert (unit["empty_tolerance"], unit["early_termination"]) == (0.4, 0.1)


@pytest.mark.parametrize("methods, formulas, expected", [
    (["segment"], ["kraus"], [["segment", "kraus"]]),
    pytest.param(["post", "segment", "frustum"], ["kraus", "engel", "exact"],
                 [["post", "-"], ["segment", "kraus"], ["segment", "engel"],
                  ["segment", "exact"], ["frustum", "kraus"], ["frustum", "engel"]],
                 marks=pytest.mark.slow),
])
def test_gradcheck_tiny(tmp_path, methods, formulas, expected):
    cfg = parse_config({"kind": "gradcheck", "scene": {"name": "marschner_lobb", "size": 6,
                                                        "image_size": 5, "tf_resolution": 4},
                        "gradcheck": {"methods": methods, "formulas": formulas, "n_slices": 4,
                                      "directions": 2}})
    d = runner.run(cfg, tmp_path, progress=False)
    rows = _metrics_table(d, "gradcheck")["rows"]
    assert [r[:2] for r in rows] == expected
    for r in rows:
        assert r[5] == 0 and r[3] < 1e-5 and r[8] is True, r  # finite, matches FD, passes


@pytest.mark.slow  # ~100 probes, each compiled: 1-2 minutes on 2 cores
def test_stability_tiny(tmp_path):
    cfg = parse_config({"kind": "stability", "stability": {
        "eps": [0.0, 1e-10], "table_sizes": [8], "decade_lo": -1, "decade_hi": 1,
        "points_per_decade": 1, "n_segments": 64}})
    d = runner.run(cfg, tmp_path, progress=False)
    eps = _metrics_table(d, "eps")["rows"]
    assert eps[0][4] > 0  # eps = 0: NaN gradients where a segment lies in empty bins
    assert eps[1][3] == 0 and eps[1][4] == 0  # eps = 1e-10: none
    deg = _metrics_table(d, "degenerate")["rows"]
    assert all(r[-1] == 0 and r[-2] == 0 for r in deg)  # no NaN/Inf in any degenerate case
    dec = _metrics_table(d, "decades")["rows"]
    assert dec[0][0] == "f32" and dec[0][1] < 1e-6
    for f in ("eps", "decades", "tables"):
        assert (d / "plots" / f"{f}.png").is_file()
