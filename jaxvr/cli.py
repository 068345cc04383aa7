"""The `jaxvr` command line: a thin layer over the library and `jaxvr.runner`.

    jaxvr run CONFIG [--out DIR] [--set key.path=value ...]   run an experiment config
    jaxvr run --resume RUN_DIR                                finish an interrupted run
    jaxvr fit [--scene S] [--solver S ...] [--steps N] [...]  fit a TF (a `fit` config)
    jaxvr info                         versions and devices
    jaxvr fit --volume PATH --cameras FILE [--images DIR] [...]  fit a TF to your own images
    jaxvr render [--out DIR] [...]     render the bundled default scene (or a data set) to EXR + PNG
    jaxvr render --volume PATH --tf FILE --cameras FILE   render your volume from your cameras
"""

import argparse
import importlib.metadata
import os
import sys
import time

from jaxvr import compile_cache


def _info(_args) -> int:
    import jax

    for pkg in ("jaxvr", "jax", "jaxlib", "equinox", "optimistix", "jaxopt", "numpy", "OpenEXR",
                "scikit-image"):
        try:
            print(f"{pkg:14s} {importlib.metadata.version(pkg)}")
        except importlib.metadata.PackageNotFoundError:
            print(f"{pkg:14s} (not installed)")
    print(f"{'devices':14s} {', '.join(str(d) for d in jax.devices())}")
    return 0


# the scenes `jaxvr render --scene` draws (`_scene`)


def _scene(name: str):
    """Volume, TF table and camera of the built-in scene `name`: the runner's registry
    (`jaxvr.runner.scenes`, the same scenes a config names), at 256^2 and 64 TF bins."""
    from jaxvr.runner.config import SceneConfig
    from jaxvr.runner.scenes import make_scene

    scene = make_scene(SceneConfig(name=name, size=64, downsample=2, image_size=256))
    return scene.volume, scene.tf(64), scene.camera


def _render(args) -> int:
    import numpy as np

    import jaxvr

    if args.slices < 2:
        print(f"error: --slices must be >= 2, got {args.slices}", file=sys.stderr)
        return 2
    try:
        background = tuple(float(x) for x in args.background.split(","))
        if len(background) != 3:
            raise ValueError
    except ValueError:
        print(f"error: --background expects r,g,b (three numbers), got {args.background!r}",
              file=sys.stderr)
        return 2
    if _refuse_out(args.out):
        return 2
    own = (args.volume, args.tf, args.cameras)
    if any(x is not None for x in own):
        if None in own:
            print("error: rendering your own volume needs --volume, --tf and --cameras",
                  file=sys.stderr)
            return 2
        if args.scene is not None:
            print("error: give --scene or --volume, not both", file=sys.stderr)
            return 2
        for flag, path, kind in (("--volume", args.volume, "path"), ("--tf", args.tf, "file"),
                                 ("--cameras", args.cameras, "file")):
            if _refuse_input(flag, path, kind):
                return 2
        if args.downsample < 1:
            print(f"error: --downsample must be >= 1, got {args.downsample}", file=sys.stderr)
            return 2
        try:
            return _render_files(args, background)
        except (ValueError, FileNotFoundError) as err:
            return _failed(err)
    name = args.scene or "default"
    vol, tf, cam = _scene(name)
    t0 = time.perf_counter()
    img = jaxvr.render(vol, tf, cam, method=args.method, n_slices=args.slices)
    img = np.asarray(img)
    elapsed = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    base = os.path.join(args.out, f"{name}_{args.method}")
    jaxvr.io.write_exr(base + ".exr", img)
    jaxvr.io.write_png(base + ".png", img, background=background)
    print(f"rendered {name} ({args.method}, {args.slices} slices, "
          f"{img.shape[1]}x{img.shape[0]}) in {elapsed:.2f} s including compilation")
    print(f"wrote {base}.exr and {base}.png")
    return 0


def _render_files(args, background) -> int:
    """`jaxvr render --volume PATH --tf FILE --cameras FILE`: one EXR + PNG per camera, named
    after the cameras file's image names."""
    import numpy as np

    import jaxvr
    from jaxvr import views

    tf = jaxvr.load_tf(args.tf)
    vol = jaxvr.io.read_volume(args.volume)
    vol = jaxvr.Volume(np.asarray(vol.fields[:1], np.float32), spacing=vol.spacing,
                       origin=vol.origin, names=vol.names[:1])
    if args.downsample > 1:
        vol = vol.downsampled(args.downsample)
    if tf.ndim == 2:  # jaxvr's 2-D TFs of files are value x gradient magnitude (`jaxvr fit`)
        vol = vol.with_gradient_magnitude(field=0)
    elif tf.ndim != 1:
        raise ValueError(f"--tf: {args.tf} is a {tf.ndim}-D TF; rendering a file takes a 1-D "
                         "(value) or 2-D (value x gradient magnitude) TF")
    cams, names, _ = views.read_cameras(args.cameras)
    names = [n if n else f"view{i:03d}" for i, n in enumerate(names)]
    # the reference images, by path without extension (a name may omit it; we write both)
    theirs = {os.path.abspath(os.path.splitext(os.path.join(os.path.dirname(args.cameras), n))[0])
              for n in names}
    for n in names:
        stem = os.path.join(args.out, os.path.splitext(os.path.basename(n))[0])
        if os.path.abspath(stem) in theirs:
            raise ValueError(f"--out {args.out}: rendering would overwrite the reference "
                             f"image {stem}.png/.exr that --cameras names; choose another "
                             "--out")
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    imgs = np.asarray(jaxvr.render(vol, tf, cams, method=args.method, n_slices=args.slices))
    elapsed = time.perf_counter() - t0
    for img, name in zip(imgs, names, strict=True):
        base = os.path.join(args.out, os.path.splitext(os.path.basename(name))[0])
        jaxvr.io.write_exr(base + ".exr", img)
        jaxvr.io.write_png(base + ".png", img, background=background)
    print(f"rendered {len(imgs)} views of {os.path.basename(args.volume)} ({args.method}, "
          f"{args.slices} slices, {imgs.shape[2]}x{imgs.shape[1]}) in {elapsed:.2f} s "
          f"including compilation; wrote EXR and PNG files under {args.out}/")
    return 0


def _refuse_out(path: str) -> bool:
    """Whether `path` cannot be the output directory (then the error is printed), checked
    before anything runs; the directory itself is created by whoever writes into it."""
    here = os.path.abspath(path)
    while not os.path.exists(here):
        here = os.path.dirname(here)
    msg = None
    if not os.path.isdir(here):
        msg = f"{here} is a file, not a directory"
    elif not os.access(here, os.W_OK | os.X_OK):
        msg = f"{here} is not writable"
    if msg is not None:
        print(f"error: --out {path}: {msg}", file=sys.stderr)
    return msg is not None


def _refuse_input(flag: str, path: str, kind: str) -> bool:
    """Whether an input `path` given by `flag` is missing (then the error is printed); `kind`:
    "file", "dir" or "path" (either)."""
    p = os.path.expanduser(path)
    ok = {"file": os.path.isfile, "dir": os.path.isdir, "path": os.path.exists}[kind](p)
    if not ok:
        what = {"file": "file", "dir": "directory", "path": "file or directory"}[kind]
        why = "is not a " + what if os.path.exists(p) else "does not exist"
        print(f"error: {flag} {path}: {why}", file=sys.stderr)
    return not ok


def _failed(err: BaseException) -> int:
    """One line for a run stopped by bad input found while running (the run directory keeps
    the state and the message; `--resume` continues it)."""
    print(f"error: {err}", file=sys.stderr)
    return 1


def _run(args) -> int:
    from jaxvr import runner

    progress = False if args.no_progress else None
    was_complete = False
    try:
        if args.resume is not None:
            if args.config is not None or args.set:
                print("error: --resume RUN_DIR takes no CONFIG and no --set (the run keeps its "
                      "own config.yaml)", file=sys.stderr)
                return 2
            try:
                was_complete = runner.read_status(args.resume).get("state") == "complete"
            except (OSError, ValueError):
                was_complete = False  # resume says what is wrong with the directory
            run_dir = runner.resume(args.resume, progress=progress)
        else:
            if args.config is None:
                print("error: give CONFIG (a YAML file) or --resume RUN_DIR", file=sys.stderr)
                return 2
            cfg = runner.load_config(args.config, args.set)
            if _refuse_out(args.out):
                return 2
            print(f"running {cfg.kind} experiment {cfg.run_name!r} under {args.out}/",
                  flush=True)
            run_dir = runner.run(cfg, args.out, resume=not args.new, progress=progress)
    except runner.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except runner.RunDirError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as err:  # bad input found while running; a missing data
        return _failed(err)  # package, a folder it may not write: one line, not a traceback
    if was_complete:
        print(f"{run_dir} was complete already: nothing computed")
        print(f"report: {os.path.abspath(run_dir / 'index.html')}")
        return 0
    return _report(run_dir)


def _fields(text: str) -> list[str]:
    """`--fields value,gradient` as a list (checked with the config)."""
    return [f.strip() for f in text.split(",") if f.strip()]


def _data_section(args) -> dict:
    """The `data` section that `jaxvr fit --volume ...` stands for (paths made absolute, so a
    resumed run finds them from anywhere)."""
    absolute = lambda p: os.path.abspath(os.path.expanduser(p)) if p else ""  # noqa: E731
    data = {"volume": absolute(args.volume), "cameras": absolute(args.cameras),
            "images": absolute(args.images), "fields": _fields(args.fields),
            "encoding": args.encoding, "downsample": args.downsample,
            "unit_distance": args.unit_distance}
    if args.validation_cameras:
        data["validation_cameras"] = absolute(args.validation_cameras)
    if args.init_tf:
        data["initial_tf"] = absolute(args.init_tf)
    if args.background:
        data["background"] = [float(x) for x in args.background.split(",")]
    return data


def _fit(args) -> int:
    from jaxvr import runner

    own = args.volume is not None
    if own and args.cameras is None:
        print("error: --volume needs --cameras FILE (the images' cameras)", file=sys.stderr)
        return 2
    if not own and (args.cameras or args.images or args.validation_cameras):
        print("error: --cameras/--images/--validation-cameras need --volume PATH",
              file=sys.stderr)
        return 2
    if own and args.scene is not None:
        print("error: give --scene or --volume, not both", file=sys.stderr)
        return 2
    fit = {"solvers": args.solver or ["lm"], "max_steps": args.steps,
           "n_views": args.views, "method": args.method, "tf_resolution": args.tf_resolution}
    data = {"kind": "fit", "name": args.name, "fit": fit}
    if own:
        for flag, path, kind in (("--volume", args.volume, "path"),
                                 ("--cameras", args.cameras, "file"),
                                 ("--validation-cameras", args.validation_cameras, "file"),
                                 ("--images", args.images, "dir"),
                                 ("--init-tf", args.init_tf, "file")):
            if path and _refuse_input(flag, path, kind):
                return 2
        try:
            data["data"] = _data_section(args)
        except ValueError:
            print(f"error: --background expects r,g,b (three numbers), got {args.background!r}",
                  file=sys.stderr)
            return 2
        fit["validation_views"] = 0
        fit["n_slices"] = args.slices
    else:
        data["scene"] = {"name": args.scene or "default", "size": args.size,
                         "image_size": args.image_size}
    try:
        cfg = runner.parse_config(runner.apply_overrides(data, args.set))
        if _refuse_out(args.out):
            return 2
        what = cfg.scene.name if cfg.data is None else os.path.basename(cfg.data.volume)
        print(f"fitting ({', '.join(cfg.fit.solvers)}) on {what} under {args.out}/",
              flush=True)
        run_dir = runner.run(cfg, args.out, resume=not args.new,
                             progress=False if args.no_progress else None)
    except runner.ConfigError as err:
        flag = _FIT_FLAGS.get(err.path.split("[")[0])
        print(f"error: {err}" + (f" (from {flag})" if flag else ""), file=sys.stderr)
        return 2
    except runner.RunDirError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as err:
        return _failed(err)
    return _report(run_dir)


# the config keys `jaxvr fit`'s flags set, for its error messages
_FIT_FLAGS = {"fit.max_steps": "--steps", "fit.n_views": "--views", "fit.method": "--method",
              "fit.tf_resolution": "--tf-resolution", "scene.size": "--size",
              "scene.image_size": "--image-size", "scene.name": "--scene", "name": "--name",
              "fit.solvers": "--solver", "fit.n_slices": "--slices",
              "data.volume": "--volume", "data.cameras": "--cameras", "data.images": "--images",
              "data.validation_cameras": "--validation-cameras", "data.fields": "--fields",
              "data.encoding": "--encoding", "data.background": "--background",
              "data.downsample": "--downsample", "data.unit_distance": "--unit-distance",
              "data.initial_tf": "--init-tf"}


def _report(run_dir) -> int:
    from jaxvr import runner

    st = runner.read_status(run_dir)
    metrics = runner.read_json(run_dir / "metrics.json")
    for table in metrics.get("tables", []):
        if table["name"] in metrics.get("headline", []):
            print(f"\n{table['title']}\n\n{table['markdown']}")
    for note in metrics.get("notes", []):
        print(f"note: {note}")
    print(f"{st.get('state')}: {st.get('units_computed')} units computed, "
          f"{st.get('units_reused')} reused")
    print(f"report: {os.path.abspath(run_dir / 'index.html')}")
    return 0


def main(argv=None) -> int:
    """Entry point of the `jaxvr` console script; `argv` defaults to `sys.argv[1:]`."""
    parser = argparse.ArgumentParser(prog="jaxvr", description=__doc__.splitlines()[0])
    parser.add_argument("--compile-cache", metavar="DIR|off", default=None,
                        help="keep compiled programs in DIR between runs, or 'off' (default: "
                        f"${compile_cache.ENV}, else ~/.cache/jaxvr/xla)")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="versions and devices").set_defaults(func=_info)
    rr = sub.add_parser("run", help="run an experiment config (see docs/runner.md)")
    rr.add_argument("config", nargs="?", help="YAML config, e.g. configs/quickstart.yaml")
    rr.add_argument("--out", default="runs", help="parent directory of run directories "
                    "(default: runs)")
    rr.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                    help="override a config key (value parsed as YAML); repeatable")
    rr.add_argument("--resume", metavar="RUN_DIR", help="continue this interrupted run")
    rr.add_argument("--new", action="store_true", help="always start a new run directory, "
                    "even if an unfinished run of the same config is in --out")
    rr.add_argument("--no-progress", action="store_true", help="no progress bars")
    rr.set_defaults(func=_run)
    from jaxvr import METHODS
    from jaxvr.fitting import SOLVERS
    from jaxvr.runner.config import DATA_FIELDS, SCENES
    from jaxvr.views import ENCODINGS

    ff = sub.add_parser("fit", help="fit a TF: to your own images of your own volume "
                        "(--volume, --cameras), or to views of a built-in scene rendered from "
                        "a known TF (--scene)", description="Fit a TF. Your data: --volume "
                        "PATH --cameras FILE [--images DIR] [--validation-cameras FILE]; "
                        "the run directory then holds the fitted TF (tf.json) and its "
                        "ParaView/VTK export. Without --volume: a built-in scene.")
    ff.add_argument("--volume", metavar="PATH", help="your volume: a file (.nii, .nii.gz, "
                    ".nrrd, .nhdr, .mha, .mhd, .vti, .vtk, .npy, .inv3) or a DICOM folder")
    ff.add_argument("--cameras", metavar="FILE", help="the images' cameras: VTK/ParaView "
                    "camera JSON or transforms.json (docs/own-data.md)")
    ff.add_argument("--images", metavar="DIR", help="folder of the images the cameras file "
                    "names (default: the cameras file's folder)")
    ff.add_argument("--validation-cameras", metavar="FILE", help="cameras file of held-out "
                    "images, for held-out PSNR")
    ff.add_argument("--fields", default="value", help="TF axes, comma-separated, from "
                    f"{', '.join(DATA_FIELDS)} (default: value; value,gradient for a 2-D TF)")
    ff.add_argument("--encoding", choices=ENCODINGS, default="srgb", help="PNG colour "
                    "encoding (default srgb; linear for VTK/ParaView screenshots)")
    ff.add_argument("--background", metavar="R,G,B", help="the images' background colour in "
                    "their encoding, for RGB images (default: read from the image borders)")
    ff.add_argument("--downsample", type=int, default=1, help="block-average the volume by "
                    "this factor first (default 1)")
    ff.add_argument("--init-tf", metavar="FILE", help="start from this TF: a jaxvr TF file or "
                    "a ParaView colour-map preset JSON (default: flat grey)")
    ff.add_argument("--unit-distance", type=float, default=0.0, help="opacity unit distance "
                    "of the ParaView/VTK export, world units (default: the smallest voxel "
                    "spacing; for a 2-D TF, VTK's sample distance: VTK corrects no 2-D TF)")
    ff.add_argument("--slices", type=int, default=64, help="slices per render, your data "
                    "(default 64)")
    ff.add_argument("--scene", choices=SCENES, default=None, help="built-in scene "
                    "(default: default)")
    ff.add_argument("--solver", action="append", choices=SOLVERS, help="repeatable; default "
                    "lm")
    ff.add_argument("--steps", type=int, default=15, help="solver steps (default 15)")
    ff.add_argument("--views", type=int, default=4, help="training views of a built-in scene "
                    "(default 4)")
    ff.add_argument("--method", choices=METHODS, default="frustum", help="sampling method "
                    "(default frustum)")
    ff.add_argument("--size", type=int, default=32, help="grid points per axis of a built-in "
                    "scene (default 32)")
    ff.add_argument("--image-size", type=int, default=32, help="image size of a built-in "
                    "scene (default 32)")
    ff.add_argument("--tf-resolution", type=int, default=16, help="fitted TF bins per axis "
                    "(default 16)")
    ff.add_argument("--name", default="fit", help="run directory prefix (default fit)")
    ff.add_argument("--out", default="runs", help="parent directory of run directories "
                    "(default: runs)")
    ff.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                    help="override a config key (docs/runner.md); repeatable")
    ff.add_argument("--new", action="store_true", help="always start a new run directory")
    ff.add_argument("--no-progress", action="store_true", help="no progress bars")
    ff.set_defaults(func=_fit)
    r = sub.add_parser("render", help="render a built-in scene, or your volume with a TF file "
                       "from your cameras, to EXR and PNG")
    r.add_argument("--volume", metavar="PATH", help="your volume (as for `jaxvr fit`); needs "
                   "--tf and --cameras")
    r.add_argument("--tf", metavar="FILE", help="a TF file (jaxvr's .tf.json, from `jaxvr fit` "
                   "or jaxvr.save_tf)")
    r.add_argument("--cameras", metavar="FILE", help="cameras file (VTK/ParaView JSON or "
                   "transforms.json): one image per camera, named as the file names them")
    r.add_argument("--scene", choices=SCENES, default=None,
                   help="built-in scene (default: default)")
    r.add_argument("--method", choices=METHODS, default="frustum", help="sampling method "
                   "(default frustum)")
    r.add_argument("--downsample", type=int, default=1, help="block-average --volume by this "
                   "factor first, as `jaxvr fit --downsample` did (default 1)")
    r.add_argument("--slices", type=int, default=128, help="slices (default 128)")
    r.add_argument("--background", metavar="R,G,B", default="1,1,1", help="PNG background, "
                   "linear (default 1,1,1: white)")
    r.add_argument("--out", default="out", help="output directory (default: out)")
    r.set_defaults(func=_render)
    args = parser.parse_args(argv)
    compile_cache.enable(args.compile_cache)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        hint = "; `jaxvr run CONFIG` again (or --resume RUN_DIR) continues it" \
            if args.command in ("run", "fit") else ""
        print(f"\ninterrupted{hint}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
