"""Compiling: how many programs one render compiles, that a second render of the same shapes
compiles none, and that the persistent compilation cache (`jaxvr.compile_cache`) makes a second
process hit it instead of compiling (docs/compile-time.md)."""

import collections
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvr
from jaxvr import compile_cache, datasets

F64 = jnp.float64
# Backend compiles of one render from empty in-memory caches, besides its own `_render_impl`:
# the eager work before the jit (the TF's table and its integral tables, the slice depths).
# Measured at 1-D TFs on float64 data: 13 view-aligned, 8 object-aligned. A change that adds
# programs to every first render fails here; lower these when it removes some.
OTHER_PROGRAMS = {"view": 13, "object": 8}


@pytest.fixture
def programs():
    """A Counter of backend compiles by function name, recorded while the test runs."""
    seen = collections.Counter()

    def on(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            seen[kw.get("fun_name", "?")] += 1

    jax.monitoring.register_event_duration_secs_listener(on)
    yield seen
    jax.monitoring.unregister_event_duration_listener(on)


def scene(seed=0, size=(10, 12)):
    vol = datasets.marschner_lobb(10, dtype=F64)
    rng = np.random.default_rng(seed)
    tf = jaxvr.Grid.from_table(rng.uniform(0.0, 3.0, (8,)), rng.uniform(0.1, 0.9, (8, 3)),
                               domain=[(0, 1)], parameterization="bounded")
    cam = jaxvr.look_at((2.0, -1.3, 1.1 + 0.1 * seed), (0, 0, 0), image_size=size, width=4.0,
                        dtype=F64)
    return vol, tf, cam


@pytest.mark.parametrize("slicing", ["view", "object"])
@pytest.mark.parametrize("method", ["post", "frustum"])
def test_a_render_compiles_one_program_of_its_own(programs, method, slicing):
    vol, tf, cam = scene(size=(10, 13))  # a size no other test of this file renders
    vol2, tf2, cam2 = scene(seed=1, size=(10, 13))
    jax.clear_caches()
    programs.clear()
    jax.block_until_ready(jaxvr.render(vol, tf, cam, method=method, n_slices=9,
                                       slicing=slicing))
    own = programs.pop("jit(_render_impl)", 0)
    assert own == 1, f"render compiled its own program {own} times"
    assert sum(programs.values()) <= OTHER_PROGRAMS[slicing], dict(programs)
    # another TF and (view-aligned) another camera of the same shapes: nothing to compile.
    # Object-aligned slicing plans its intermediate image per view direction (static sizes),
    # so there only the TF changes
    programs.clear()
    jax.block_until_ready(jaxvr.render(vol2, tf2, cam2 if slicing == "view" else cam,
                                       method=method, n_slices=9, slicing=slicing))
    assert sum(programs.values()) == 0, dict(programs)


def test_the_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "x"))
    assert compile_cache.default_dir() == tmp_path / "x"
    for off in ("off", "OFF", "0", "none", ""):
        monkeypatch.setenv(compile_cache.ENV, off)
        assert compile_cache.default_dir() is None
    monkeypatch.delenv(compile_cache.ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "c"))
    assert compile_cache.default_dir() == tmp_path / "c" / "jaxvr" / "xla"
    # a directory JAX already has (here the test run's own) is kept
    assert compile_cache.enable(tmp_path / "other") == \
        compile_cache.Path(jax.config.jax_compilation_cache_dir)


SECOND_PROCESS = textwrap.dedent("""
    import json, sys
    import jax
    import jaxvr
    # a cache hit is announced just before the compile event of its program, which JAX
    # records around compiling *or loading* it
    hit, programs = [False], []
    def on_event(e, **k):
        if e == "/jax/compilation_cache/cache_hits":
            hit[0] = True
    def on_duration(e, d, **k):
        if e == "/jax/core/compile/backend_compile_duration":
            programs.append((k.get("fun_name"), hit[0]))
            hit[0] = False
    jax.monitoring.register_event_listener(on_event)
    jax.monitoring.register_event_duration_secs_listener(on_duration)
    where = jaxvr.compile_cache.enable()
    vol = jaxvr.datasets.marschner_lobb(10)
    tf = jaxvr.Grid.constant((8,), domain=[(0, 1)], tau=2.0)
    cam = jaxvr.look_at((2.0, -1.3, 1.1), (0, 0, 0), image_size=(12, 12), width=4.0)
    jax.block_until_ready(jaxvr.render(vol, tf, cam, method="segment", n_slices=9))
    print(json.dumps({"dir": str(where), "programs": programs}))
""")


def test_a_second_process_hits_the_persistent_cache(tmp_path):
    env = {**os.environ, compile_cache.ENV: str(tmp_path / "xla")}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)

    def run():
        out = subprocess.run([sys.executable, "-c", SECOND_PROCESS], env=env, check=True,
                             capture_output=True, text=True, timeout=300)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first, second = run(), run()
    assert first["dir"] == str(tmp_path / "xla")
    assert ["jit(_render_impl)", False] in first["programs"]
    assert not any(h for _, h in first["programs"])
    assert any((tmp_path / "xla").iterdir())
    # the render's program comes from the disk: the same program in a new process has the
    # same cache key
    assert ["jit(_render_impl)", True] in second["programs"], second
