"""Experiments from configs: `run(config, workdir) -> run directory`.

    import jaxvr.runner as runner
    cfg = runner.load_config("configs/quickstart.yaml", ["scene.size=24"])
    run_dir = runner.run(cfg, "runs")          # a new directory under runs/, or the unfinished
                                                # run of the same config there, resumed
    runner.resume(run_dir)                      # finish an interrupted run

Each run writes a new directory (see `jaxvr.runner.rundir` for its layout) with the resolved
config, the environment, per-unit results, images (EXR + PNG), plots, tables, `metrics.json`
and `index.html`. Experiment kinds: `render`, `time_vs_error`, `stability`, `gradcheck`, `fit`,
`paper_fig5`, `paper_fig6`, `paper_table1` (`jaxvr.runner.kinds`). `docs/runner.md` describes
the configs key by key.
"""

from __future__ import annotations

import datetime as _dt
import traceback
from pathlib import Path

from .. import compile_cache
from .config import (
    KINDS,
    Config,
    ConfigError,
    apply_overrides,
    config_hash,
    load_config,
    parse_config,
    to_dict,
    to_yaml,
)
from .rundir import (
    RunContext,
    RunDirError,
    atomic_write_text,
    create_run_dir,
    find_resumable,
    read_json,
    read_status,
    write_json,
)

__all__ = ["KINDS", "Config", "ConfigError", "RunDirError", "apply_overrides", "config_hash",
           "load_config", "parse_config", "resume", "run", "to_dict", "to_yaml"]


def _now() -> str:
    return _dt.datetime.now().isoformat(timespec="seconds")


def run(config, workdir, *, overrides=(), resume: bool = True, progress: bool | None = None
        ) -> Path:
    """Run the experiment `config` (a `Config`, or a YAML path with `overrides`) under the
    parent directory `workdir`; returns the run directory.

    With `resume=True` an unfinished run of the same resolved config in `workdir` (same config
    hash, state not complete) is continued: its finished units are kept. Otherwise, and when
    there is none, a new directory is created; an existing one is never reused or overwritten.
    `progress`: tqdm bars (None: only on a terminal).
    """
    compile_cache.enable()  # $JAXVR_COMPILE_CACHE moves it or turns it off
    cfg = config if isinstance(config, Config) else load_config(config, overrides)
    if isinstance(config, Config) and overrides:
        cfg = parse_config(apply_overrides(to_dict(cfg), overrides))
    h = config_hash(cfg)
    run_dir = find_resumable(workdir, h) if resume else None
    if run_dir is None:
        run_dir = create_run_dir(workdir, cfg.run_name, h)
    if not (run_dir / "status.json").exists():  # new, or killed before its set-up was written
        from .environment import environment

        atomic_write_text(run_dir / "config.yaml", to_yaml(cfg))
        write_json(run_dir / "environment.json", environment())
        write_json(run_dir / "status.json", {"state": "created", "config_hash": h,
                                             "kind": cfg.kind, "created": _now()})
    return _execute(run_dir, cfg, progress=progress)


def resume(run_dir, *, progress: bool | None = None) -> Path:
    """Continue the run in `run_dir` from its own `config.yaml`, skipping finished units. A
    complete run is left untouched (its directory is returned as is)."""
    compile_cache.enable()
    run_dir = Path(run_dir)
    status = read_status(run_dir)
    if not (run_dir / "config.yaml").exists() or not status:
        raise RunDirError(f"{run_dir} is not a jaxvr run directory (no config.yaml/status.json)")
    cfg = load_config(run_dir / "config.yaml")
    if config_hash(cfg) != status.get("config_hash"):
        raise RunDirError(f"{run_dir}/config.yaml does not match the hash in status.json "
                          f"({config_hash(cfg)} != {status.get('config_hash')}): edited?")
    if status.get("state") == "complete":
        return run_dir
    return _execute(run_dir, cfg, progress=progress)


def _precision(cfg: Config):
    """float64 on for the run when a scene asks for it (`scene.dtype: float64`)."""
    import contextlib

    import jax

    scenes = [cfg.scene] if cfg.scene is not None else []
    if cfg.time_vs_error is not None:
        scenes += list(cfg.time_vs_error.scenes)
    if any(s.dtype == "float64" for s in scenes):
        return jax.enable_x64(True)
    return contextlib.nullcontext()


def _execute(run_dir: Path, cfg: Config, *, progress) -> Path:
    from . import kinds
    from .report import write_report
    from .rundir import RunLock

    with RunLock(run_dir) as lock:
        status = read_status(run_dir)
        if status.get("state") == "complete":
            raise RunDirError(f"{run_dir} is complete; it is never written again")
        # "running" with the lock free: the last attempt was killed (SIGKILL, power loss) and
        # could not say so; its partial files are gone (the lock removed them), its units kept
        killed = status.get("state") == "running"
        if killed:
            status["killed_attempts"] = int(status.get("killed_attempts", 0)) + 1
        status.update(state="running", started=_now(),
                      attempts=int(status.get("attempts", 0)) + 1)
        status.pop("error", None)
        ctx = RunContext(run_dir, progress=progress)
        if killed:
            ctx.note(f"attempt {status['attempts'] - 1} was killed while running; resumed "
                     f"(its finished units kept, {lock.removed_temporaries} partial file(s) "
                     "removed)")
        env = read_json(run_dir / "environment.json")
        config_yaml = (run_dir / "config.yaml").read_text()
        # everything from here in the try: Ctrl-C at any moment (during the report or the last
        # status write included) leaves the run "interrupted", never "running" or "complete";
        # a resume recomputes no finished unit and writes the report again
        try:
            write_json(run_dir / "status.json", status)
            with _precision(cfg):
                out = kinds.KIND_FUNCTIONS[cfg.kind](ctx, cfg) or {}
            status.update(state="complete", finished=_now(), units_computed=ctx.computed,
                          units_reused=ctx.reused)
            write_report(ctx, config_yaml=config_yaml, environment=env, status=status,
                         title=out.get("title", f"{cfg.run_name} ({cfg.kind})"),
                         summary=out.get("summary", {}))
            write_json(run_dir / "status.json", status)  # last: "complete" means all is written
        except BaseException as err:
            state = "interrupted" if isinstance(err, KeyboardInterrupt) else "failed"
            status.update(state=state, failed=_now(), units_computed=ctx.computed,
                          units_reused=ctx.reused,
                          error="".join(traceback.format_exception_only(err)).strip())
            status.pop("finished", None)
            write_json(run_dir / "status.json", status)
            ctx.note(f"run {state}: {status['error'] or 'KeyboardInterrupt'}; resume with "
                     f"`jaxvr run --resume {run_dir}`")
            write_report(ctx, config_yaml=config_yaml, environment=env, status=status,
                         title=f"{cfg.run_name} ({cfg.kind}): {state}", summary={})
            raise
    return run_dir
