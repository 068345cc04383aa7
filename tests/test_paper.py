"""The paper-reproduction kinds (jaxvr.runner.kinds.paper): the image measures against
hand-built images with known answers, and each kind end to end on a tiny config."""

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr import runner
from jaxvr.runner.config import ConfigError, parse_config
from jaxvr.runner.kinds import _paper_scenes as paper  # the scenes and measures

needs_ct = pytest.mark.skipif(
    not os.path.exists(jaxvr.datasets.CT_HEAD_PATH),
    reason=f"{jaxvr.datasets.CT_HEAD_PATH} missing: apt-get install -y --no-install-recommends "
           "invesalius-examples")


def ring(n=40, r=12.0, width=1.5, centre=None):
    """A closed ring of pixels (one hole) in an `n x n` mask."""
    c = (n / 2, n / 2) if centre is None else centre
    y, x = np.mgrid[:n, :n]
    d = np.hypot(y - c[0], x - c[1])
    return np.abs(d - r) <= width / 2 + 0.5


def test_coverage_counts_reference_pixels_shown():
    ref = np.zeros((20, 20), bool)
    ref[10, 2:18] = True  # a 16-pixel line
    m = ref.copy()
    m[10, 5:9] = False  # 4 pixels missing
    assert paper.isoline_coverage(m, ref) == pytest.approx(12 / 16)
    assert paper.isoline_coverage(ref, ref) == 1.0
    assert paper.isoline_coverage(np.zeros_like(ref), ref) == 0.0
    shifted = np.roll(ref, 1, axis=0)  # one pixel off: nothing exact, all within 1 pixel
    assert paper.isoline_coverage(shifted, ref, tolerance=0) == 0.0
    assert paper.isoline_coverage(shifted, ref, tolerance=1) == 1.0
    assert np.isnan(paper.isoline_coverage(ref, np.zeros_like(ref)))


def test_closedness_of_loops_and_open_curves():
    loop = ring()
    full = paper.isoline_closedness(loop, loop, tolerance=0, min_size=5)
    assert (full["curves"], full["loops"], full["pieces"], full["unbroken"],
            full["loops_closed"]) == (1, 1, 1, 1, 1)
    one_gap = loop.copy()
    one_gap[:, 20:22] &= np.arange(40)[:, None] > 20  # cut the ring's top once
    r = paper.isoline_closedness(one_gap, loop, tolerance=0, min_size=5)
    # still one piece, but the hole is gone: the loop is open
    assert (r["pieces"], r["unbroken"], r["loops_closed"]) == (1, 0, 0)
    two_gaps = one_gap.copy()
    two_gaps[:, 18:22] &= np.arange(40)[:, None] < 20  # and its bottom
    r = paper.isoline_closedness(two_gaps, loop, tolerance=0, min_size=5)
    assert (r["pieces"], r["unbroken"], r["loops_closed"]) == (2, 0, 0)
    # an open curve: unbroken when whole, two pieces with a gap; it is not a loop
    line = np.zeros((20, 30), bool)
    line[8, 2:28] = True
    assert paper.isoline_closedness(line, line, tolerance=0, min_size=5)["unbroken"] == 1
    cut = line.copy()
    cut[8, 14] = False
    r = paper.isoline_closedness(cut, line, tolerance=0, min_size=5)
    assert (r["curves"], r["loops"], r["pieces"], r["unbroken"]) == (1, 0, 2, 0)
    assert np.isnan(r["loops_closed_fraction"])
    # tolerance: a ring drawn one pixel off is closed within 1 pixel
    off = np.roll(loop, 1, axis=1)
    assert paper.isoline_closedness(off, loop, tolerance=1, min_size=5)["loops_closed"] == 1
    # reference blobs below min_size are not curves
    ref = loop.copy()
    ref[1:3, 1:3] = True
    assert paper.isoline_closedness(loop, ref, tolerance=0, min_size=5)["curves"] == 1
    assert paper.isoline_closedness(loop, ref, tolerance=0, min_size=1)["curves"] == 2


def test_high_frequency_energy_of_sinusoids():
    n = 64
    y, x = np.mgrid[:n, :n]
    f = 8 / n  # cycles per pixel, periodic on the grid
    img = 0.3 * np.sin(2 * np.pi * f * x) + 0.1 * np.cos(2 * np.pi * (3 * f) * y)
    # mean square of each component: A^2 / 2
    assert paper.high_frequency_energy(img, -1.0) == pytest.approx(np.mean((img - img.mean())
                                                                           ** 2))
    assert paper.high_frequency_energy(img, 0.5 * f) == pytest.approx(0.045 + 0.005)
    assert paper.high_frequency_energy(img, 1.5 * f) == pytest.approx(0.005)
    assert paper.high_frequency_energy(img, 3.5 * f) == pytest.approx(0.0, abs=1e-20)
    assert paper.high_frequency_energy(np.full((8, 8), 2.0), 0.0) == pytest.approx(0.0)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        paper.high_frequency_energy(np.zeros((4, 4, 3)), 0.1)


def test_line_strength_luminance_and_texture_frequency():
    img = np.zeros((1, 3, 4))
    img[0, 0] = [0.1, 0.2, 0.8, 0.9]  # blue line
    img[0, 1] = [0.6, 0.4, 0.3, 0.7]  # skin
    s = paper.line_strength(img)
    assert s[0, 0] == pytest.approx(0.7) and s[0, 1] < 0 and s[0, 2] == 0
    assert paper.luminance(img)[0, 2] == 0.0
    vol = jaxvr.Volume(np.zeros((5, 5, 11), np.float32), spacing=(1.0, 1.0, 1.0))  # x: 10 wide
    cam = jaxvr.look_at((5, -20, 2), (5, 2, 2), up=(0, 0, 1), image_size=(40, 40), width=20.0)
    # period 10 / 5 = 2 world units, pixel 0.5: 0.25 cycles per pixel
    assert paper.texture_frequency(cam, vol, (1, 0, 0), 5) == pytest.approx(0.25)


def test_crop_keeps_world_positions():
    f = np.arange(4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6)
    vol = jaxvr.Volume(f, spacing=(0.5, 1.0, 2.0), origin=(1.0, 2.0, 3.0))
    c = paper.crop(vol, (1, 2, 1), (3, 2, 2))
    assert c.shape == (2, 2, 3)
    np.testing.assert_array_equal(np.asarray(c.fields[0]), f[1:3, 2:4, 1:4])
    assert c.origin == (1.5, 4.0, 5.0)
    p = jnp.asarray([[2.0, 4.0, 5.0]], jnp.float32)
    np.testing.assert_allclose(np.asarray(c.sample(p)), np.asarray(vol.sample(p)))
    with pytest.raises(ValueError, match="does not fit"):
        paper.crop(vol, (4, 0, 0), (3, 2, 2))


def test_tfs_have_the_documented_bins():
    tf = paper.isoline_tf(value_domain=(-445.0, -355.0), value_bins=3,
                          gradient_domain=(0.0, 10.0), gradient_bins=5, line_gradients=[4.5],
                          skin_tau=1.0, line_tau=7.0, skin_color=(1, 0, 0),
                          line_color=(0, 0, 1))
    t = tf.table()
    np.testing.assert_array_equal(np.asarray(t.tau), [[0] * 5, [1, 1, 7, 1, 1], [0] * 5])
    s = paper.stripe_tf(value_domain=(0.0, 3.0), value_bins=3, periods=2, tau=2.0,
                        colors=((1, 0, 0), (0, 1, 0)))
    c = np.asarray(s.table().tau_c)
    np.testing.assert_array_equal(c[1, :, 0], [2, 0, 2, 0])
    np.testing.assert_array_equal(c[1, :, 1], [0, 2, 0, 2])
    assert np.all(c[0] == 0) and np.all(c[2] == 0)
    assert paper.value_window(-400.0, 30.0, 9) == (-535.0, -265.0)


def test_config_checks():
    with pytest.raises(ConfigError, match=r"paper_fig5\.scene\.ear_size: expected 3 numbers"):
        parse_config({"kind": "paper_fig5", "paper_fig5": {"scene": {"ear_size": [4, 4]}}})
    with pytest.raises(ConfigError, match=r"paper_table1\.scene\.value_bins: expected an odd"):
        parse_config({"kind": "paper_table1", "paper_table1": {"scene": {"value_bins": 8}}})
    with pytest.raises(ConfigError, match=r"paper_fig6\.view: expected 3 numbers"):
        parse_config({"kind": "paper_fig6", "paper_fig6": {"view": [1, 0]}})
    for k in ("fig5", "fig6", "table1"):
        cfg = runner.load_config(os.path.join(os.path.dirname(__file__), "..", "configs",
                                              f"paper_{k}.yaml"))
        assert cfg.kind == f"paper_{k}"


# ------------------------------------------------------------------------------ the kinds, tiny

TINY_SCENE = {"smoothing_mm": 0.0, "ear_start": [35, 100, 32], "ear_size": [8, 10, 8],
              "head_downsample": 16}


def run_tiny(tmp_path, data):
    run_dir = runner.run(parse_config(data), tmp_path, progress=False)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["status"]["state"] == "complete"
    return run_dir, {t["name"]: t for t in metrics["tables"]}


def rows_of(table):
    return [dict(zip(table["columns"], r, strict=True)) for r in table["rows"]]


@needs_ct
def test_fig5_kind_tiny(tmp_path):
    run_dir, tables = run_tiny(tmp_path, {
        "kind": "paper_fig5", "name": "fig5",
        "paper_fig5": {"volumes": ["ear"], "image_size": 12, "n_slices": 6,
                       "reference_step": 2.0, "min_curve_pixels": 1, "scene": TINY_SCENE}})
    rows = rows_of(tables["fig5"])
    assert [r["method"] for r in rows] == ["post", "segment", "frustum"]
    for r in rows:
        assert 0.0 <= r["coverage"] <= r["coverage ±1px"] <= 1.0
        assert isinstance(r["ref. curves"], int) and isinstance(r["pieces"], int)
        assert r["ref. curves"] >= 1 and r["pieces"] >= 0
        assert 0.0 <= r["unbroken"] <= 1.0
        assert 0.0 <= r["RMSE"] < 1.0
    assert (run_dir / "plots" / "side_by_side.png").exists()
    assert (run_dir / "images" / "ear.frustum.exr").exists()


@needs_ct
@pytest.mark.slow  # ~22 s; the fig5 and table1 kinds, run alike, stay in the default run
def test_fig6_kind_tiny(tmp_path):
    run_dir, tables = run_tiny(tmp_path, {
        "kind": "paper_fig6", "name": "fig6",
        "paper_fig6": {"image_sizes": [8], "n_slices": 6, "smoothing_mm": 0.0,
                       "downsample": 16, "reference_subpixels": 2, "reference_step": 2.0}})
    rows = rows_of(tables["fig6"])
    assert [(r["image"], r["method"]) for r in rows] == [(8, "post"), (8, "segment"),
                                                         (8, "frustum")]
    for r in rows:
        assert 0.0 <= r["RMSE"] < 1.0
        assert r["HF energy"] >= 0 and r["HF energy (ref.)"] >= 0
        assert r["HF energy of error"] >= 0


@needs_ct
def test_table1_kind_tiny(tmp_path):
    _, tables = run_tiny(tmp_path, {
        "kind": "paper_table1", "name": "table1",
        "paper_table1": {"image_size": 8, "n_slices": 4, "repeats": 1, "scene": TINY_SCENE}})
    rows = rows_of(tables["table1"])
    assert [r["paper (s)"] for r in rows] == [0.019, 0.066, 0.092]
    assert rows[0]["ratio to post"] == 1.0
    for r in rows:
        assert r["time per frame (s)"] > 0 and r["fps"] > 0 and r["compile (s)"] >= 0
