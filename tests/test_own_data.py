"""Your own data end to end: a volume file, reference images with a cameras file, `jaxvr fit`
and `jaxvr render` on them, the fitted TF in the run directory; the VTK flow's smoke test
(`examples/fit_from_vtk.py --small`)."""

import importlib.util
import json
from pathlib import Path

import imageio.v3 as iio
import nibabel as nib
import numpy as np
import pytest

import jaxvr
from jaxvr import cli, runner, views

ROOT = Path(__file__).parents[1]
SIZE = 16


def _straight_png(path, rgba):
    """Premultiplied linear RGBA -> an 8-bit sRGB PNG with straight alpha (as PNGs hold it)."""
    a = np.clip(rgba[..., 3:4], 0, 1)
    c = np.where(a > 0, rgba[..., :3] / np.where(a > 0, a, 1), 0)
    enc = jaxvr.io.srgb_encode(np.clip(c, 0, 1))
    iio.imwrite(path, np.round(255 * np.concatenate([enc, a], -1)).astype(np.uint8),
                extension=".png")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A transforms.json data set as a differentiable-rendering user has one: a NIfTI volume
    (written by nibabel), RGBA PNGs of it with their cameras, 3 training views, 1 held out.
    The images are renders of a known 1-D TF (returned, with the folder)."""
    d = tmp_path_factory.mktemp("own")
    n = 12
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    field = (1 - np.sqrt(x * x + y * y + z * z)).clip(0, 1).astype(np.float32)  # 0..1 ball
    spacing = 2.0 / (n - 1)
    affine = np.diag([spacing] * 3 + [1.0])
    affine[:3, 3] = -1.0
    nib.save(nib.Nifti1Image(np.transpose(field, (2, 1, 0)), affine), d / "ball.nii.gz")
    vol = jaxvr.io.read_volume(d / "ball.nii.gz")
    tau = np.where(np.arange(8) >= 4, 6.0, 0.5).astype(np.float32)
    col = np.tile([[0.9, 0.5, 0.2]], (8, 1)).astype(np.float32)
    col[4:] = [0.3, 0.6, 0.9]
    lo, hi = vol.value_range()
    truth = jaxvr.Grid.from_table(tau, col, domain=[(lo, hi)], parameterization="bounded")
    for part, k in (("train", 3), ("held", 1)):
        cams = jaxvr.orbit(k, radius=3.0, image_size=(SIZE, SIZE), projection="perspective",
                           fov_y=40.0)
        if part == "held":
            cams = jaxvr.stack_cameras([jaxvr.look_at((2.1, 2.1, 0.3), (0, 0, 0),
                                                      image_size=(SIZE, SIZE),
                                                      projection="perspective", fov_y=40.0)])
        imgs = np.asarray(jaxvr.render(vol, truth, cams, method="post", n_slices=32))
        (d / part).mkdir()
        names = [f"{part}/r_{i}" for i in range(k)]
        for i, img in enumerate(imgs):
            _straight_png(d / f"{names[i]}.png", img)
        views.write_transforms_json(d / f"transforms_{part}.json", cams, names)
    return d, truth


def _run_dir(out: Path) -> Path:
    (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
    return run_dir


@pytest.fixture(scope="module")
def fitted(dataset, tmp_path_factory):
    """`jaxvr fit --volume ... --cameras transforms_train.json` as a user runs it."""
    d, truth = dataset
    out = tmp_path_factory.mktemp("runs")
    code = cli.main(["fit", "--volume", str(d / "ball.nii.gz"),
                     "--cameras", str(d / "transforms_train.json"),
                     "--validation-cameras", str(d / "transforms_held.json"),
                     "--method", "post", "--slices", "32", "--tf-resolution", "8",
                     "--steps", "4", "--out", str(out), "--no-progress"])
    assert code == 0
    return _run_dir(out)


def test_fit_from_transforms_json_writes_the_tf_and_its_export(fitted, dataset):
    _, truth = dataset
    run_dir = fitted
    assert runner.read_status(run_dir)["state"] == "complete"
    tf = jaxvr.load_tf(run_dir / "tf.json")
    assert tf.ndim == 1 and tf.shape == (8,)
    assert tf.domain == truth.domain  # the data's value range, in data units
    # the ParaView preset, read as ParaView does (linear between nodes), holds the fitted
    # table's opacity per unit distance (the smallest voxel spacing) and its colour
    (preset,) = json.loads((run_dir / "tf" / "lm.paraview.json").read_text())
    u = preset["jaxvr"]["unit_distance"]
    vol = jaxvr.io.read_volume(dataset[0] / "ball.nii.gz")
    assert u == pytest.approx(min(vol.spacing))
    lo, hi = tf.domain[0]
    centres = lo + (np.arange(8) + 0.5) * (hi - lo) / 8
    table = tf.table()
    tau = np.asarray(table.tau, np.float64)
    pts = np.asarray(preset["Points"], np.float64).reshape(-1, 4)
    np.testing.assert_allclose(np.interp(centres, pts[:, 0], pts[:, 1]), -np.expm1(-tau * u),
                               rtol=1e-6, atol=1e-9)
    rgb = np.asarray(preset["RGBPoints"], np.float64).reshape(-1, 4)
    colour = np.asarray(table.tau_c, np.float64) / tau[:, None]
    for k in range(3):
        np.testing.assert_allclose(np.interp(centres, rgb[:, 0], rgb[:, 1 + k]), colour[:, k],
                                   rtol=1e-5, atol=1e-6)
    assert (run_dir / "index.html").is_file()
    for plot in ("tf", "tf_start", "views_view", "views_val", "loss"):
        assert (run_dir / "plots" / f"{plot}.png").is_file(), plot


def test_fit_from_transforms_json_improves_the_held_out_view(fitted, dataset):
    d, _ = dataset
    metrics = runner.read_json(fitted / "metrics.json")
    (table,) = [t for t in metrics["tables"] if t["name"] == "fit"]
    row = dict(zip(table["columns"], table["rows"][0], strict=True))
    held = views.load_views(d / "transforms_held.json")
    start = jaxvr.io.read_exr(fitted / "images" / "start.val0.exr")
    mse0 = float(np.mean((start - np.asarray(held.targets[0])) ** 2))
    assert row["held-out PSNR (dB)"] > 10 * np.log10(1 / mse0) + 6  # 6 dB over the start
    assert row["held-out PSNR (dB)"] > 25


def test_render_files_one_image_per_camera(fitted, dataset, tmp_path):
    d, _ = dataset
    code = cli.main(["render", "--volume", str(d / "ball.nii.gz"), "--tf",
                     str(fitted / "tf.json"), "--cameras", str(d / "transforms_train.json"),
                     "--method", "post", "--slices", "32", "--out", str(tmp_path)])
    assert code == 0
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["r_0.png", "r_1.png", "r_2.png"]
    img = jaxvr.io.read_exr(tmp_path / "r_0.exr")
    assert img.shape == (SIZE, SIZE, 4) and img[..., 3].max() > 0.5


def test_fit_starts_from_a_paraview_preset(dataset, tmp_path):
    """`--init-tf` takes a ParaView colour-map preset (written here as ParaView writes one):
    the start renders with its opacity ramp, not the flat grey."""
    d, _ = dataset
    preset = [{"Name": "ramp", "ColorSpace": "RGB",
               "RGBPoints": [0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
               "Points": [0.0, 0.0, 0.5, 0.0, 1.0, 0.6, 0.5, 0.0]}]
    (tmp_path / "ramp.json").write_text(json.dumps(preset))
    code = cli.main(["fit", "--volume", str(d / "ball.nii.gz"),
                     "--cameras", str(d / "transforms_train.json"), "--init-tf",
                     str(tmp_path / "ramp.json"), "--method", "post", "--slices", "32",
                     "--tf-resolution", "8", "--steps", "1", "--out", str(tmp_path / "runs"),
                     "--no-progress"])
    assert code == 0
    run_dir = _run_dir(tmp_path / "runs")
    start = jaxvr.io.read_exr(run_dir / "images" / "start.view0.exr")
    # red at low values (the outside of the ball), blue inside: a red-blue start, not grey
    lit = start[..., 3] > 0.05
    assert lit.any() and np.ptp(start[..., 0][lit] / start[..., 3][lit]) > 0.2


def test_render_files_refuses_to_overwrite_the_reference_images(dataset, fitted, capsys):
    d, _ = dataset
    code = cli.main(["render", "--volume", str(d / "ball.nii.gz"), "--tf",
                     str(fitted / "tf.json"), "--cameras", str(d / "transforms_train.json"),
                     "--out", str(d / "train")])
    assert code == 1
    assert "would overwrite the reference image" in capsys.readouterr().err


def test_missing_inputs_name_their_flag(tmp_path, capsys):
    assert cli.main(["fit", "--volume", str(tmp_path / "nope.nii"), "--cameras",
                     str(tmp_path / "c.json"), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"error: --volume {tmp_path / 'nope.nii'}: does not exist\n"
    (tmp_path / "v.nii").write_bytes(b"")
    assert cli.main(["fit", "--volume", str(tmp_path / "v.nii"), "--cameras",
                     str(tmp_path), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"error: --cameras {tmp_path}: is not a file\n"
    assert cli.main(["render", "--volume", str(tmp_path / "v.nii"), "--tf",
                     str(tmp_path / "t.json"), "--cameras", "c.json", "--out",
                     str(tmp_path)]) == 2
    assert "error: --tf" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["v.nii"]  # no run directory


def test_fit_flags_are_checked_before_running(dataset, tmp_path, capsys):
    d, _ = dataset
    vol = str(d / "ball.nii.gz")
    assert cli.main(["fit", "--volume", vol, "--out", str(tmp_path)]) == 2
    assert "--volume needs --cameras" in capsys.readouterr().err
    assert cli.main(["fit", "--cameras", "c.json", "--out", str(tmp_path)]) == 2
    assert "need --volume" in capsys.readouterr().err
    assert cli.main(["fit", "--volume", vol, "--cameras", "c.json", "--scene", "default",
                     "--out", str(tmp_path)]) == 2
    assert "not both" in capsys.readouterr().err
    assert cli.main(["fit", "--volume", vol, "--cameras", str(d / "transforms_train.json"),
                     "--fields", "gradient", "--out", str(tmp_path)]) == 2
    assert "data.fields" in capsys.readouterr().err
    assert cli.main(["fit", "--volume", vol, "--cameras", str(d / "transforms_train.json"),
                     "--background", "1,1", "--out", str(tmp_path)]) == 2
    assert "(from --background)" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing was run


def test_data_config_replaces_the_scene():
    data = {"kind": "fit", "data": {"volume": "v.nii", "cameras": "c.json"}}
    cfg = runner.parse_config(data)
    assert cfg.scene is None and cfg.data.fields == ("value",) and cfg.data.encoding == "srgb"
    with pytest.raises(runner.ConfigError, match="scene: a config with a 'data' section"):
        runner.parse_config({**data, "scene": {"name": "default"}})
    with pytest.raises(runner.ConfigError, match="data.cameras: missing required key"):
        runner.parse_config({"kind": "fit", "data": {"volume": "v.nii"}})
    with pytest.raises(runner.ConfigError, match="data.encoding: expected one of"):
        runner.parse_config({"kind": "fit", "data": {**data["data"], "encoding": "gamma"}})
    with pytest.raises(runner.ConfigError, match="data: section for kind 'fit'"):
        runner.parse_config({"kind": "render", "data": data["data"]})


def _example():
    spec = importlib.util.spec_from_file_location("fit_from_vtk",
                                                  ROOT / "examples" / "fit_from_vtk.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("case", ["1d", pytest.param("2d", marks=pytest.mark.slow)])
def test_fit_from_vtk_smoke(tmp_path, case):
    """The VTK flow, tiny: VTK renders the CT head, jaxvr fits from the files, the export goes
    back to VTK. Asserts the flow completes and the fit beats a blank render; the accuracy
    figures are the full example's (docs/own-data.md)."""
    ex = _example()
    why = ex.unavailable()
    if why:
        pytest.skip(why)
    assert ex.main(["--small", "--tf", case, "--out", str(tmp_path)]) == 0
    (res,) = json.loads((tmp_path / "results.json").read_text())
    held = views.read_images(sorted((tmp_path / case / "held_out").glob("*.png")),
                             encoding="linear")[0]
    blank = float(10 * np.log10(1 / np.mean(np.asarray(held[..., :3], np.float64) ** 2)))
    assert res["held_out_psnr_db"] > blank + 3
    assert np.isfinite(res["round_trip_psnr_db"]) and res["round_trip_psnr_db"] > blank + 3
    assert np.isfinite(res["renderers_cap_psnr_db"])
