"""The prepared GPU call (experiments/gpu.sh, issue 7 item 5) on this machine at its small size:
every section runs, writes its table, and the variants (each way of cutting the image) render
the default's image. Slow (about 2 minutes on 2 cores): run it before spending device time on
the script (`python -m pytest -m slow tests/test_experiments.py`)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_gpu_script_runs_every_section_at_small_size(tmp_path):
    env = dict(os.environ, OUT=str(tmp_path), PY=sys.executable)
    log = subprocess.run(["bash", str(ROOT / "experiments" / "gpu.sh"), "--small"], env=env,
                         capture_output=True, text=True, timeout=900, check=True).stdout
    assert re.findall(r"^rc=(\d+)$", log, re.M) == ["0", "0", "0"], log
    text = (tmp_path / "perf_gpu.md").read_text()
    for header in ("### Paper Table 1", "### Gradient of a loss", "### Variants"):
        assert header in text, header
    rows = [line.split("|")[1:-1] for line in text.splitlines()
            if line.startswith("| post |") or line.startswith("| frustum |")]
    variants = [r for r in rows if len(r) == 6]  # method, variant, time, compile, ratio, diff
    assert len(variants) == 12
    assert all(float(r[5]) <= 1e-6 for r in variants), variants
    assert re.search(r"^jax \d+\.\d+", (tmp_path / "env.txt").read_text(), re.M)
