"""Every notebook in notebooks/ runs on a real Jupyter kernel (nbclient + ipykernel).

Scaled down (``LAPJAX_SMALL=1``): each study trains for a few hundred env steps with tiny
networks and 2 seeds, so the test checks that the notebook runs end to end and writes
its figures, not what it finds.  ``notebooks/execute.py`` starts a kernel of this Python
(a kernelspec in a temporary directory) and fails on the first cell error.  The studies
are compile-bound when scaled down, so two run at a time (one per core of a 2-core
machine), each in its own process.

The committed notebooks must carry the outputs of their full-scale run (``make
notebooks``), figures included, so a reader browsing the repository sees them.
"""

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUNNER = ROOT / "notebooks" / "execute.py"
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
EXPECTED = {"planner_walkthrough", "sample_efficiency", "paper_figures", "reward_shaping",
            "planning_by_gradient", "task_precision"}


def _execute(path: Path, out: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "LAPJAX_SMALL"}
    return subprocess.run([sys.executable, str(RUNNER), "--small", "--out", str(out), str(path)],
                          capture_output=True, text=True, timeout=1200, env=env)


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """{notebook stem: (completed process, output dir)}, all executed scaled down."""
    out = tmp_path_factory.mktemp("notebooks")
    with ThreadPoolExecutor(max_workers=2) as pool:
        # longest first, so the two workers finish close together
        order = sorted(NOTEBOOKS, key=lambda p: p.stat().st_size, reverse=True)
        futures = {p.stem: pool.submit(_execute, p, out) for p in order}
        return {k: (f.result(), out / k) for k, f in futures.items()}


def test_every_study_is_there():
    assert EXPECTED <= {p.stem for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_scaled_down(path, executed):
    """A fresh kernel runs every cell (a cell error fails the run) and the study writes
    at least one PNG figure into its output directory and shows it inline."""
    proc, out = executed[path.stem]
    assert proc.returncode == 0, proc.stderr[-4000:]
    pngs = sorted(out.rglob("*.png"))
    assert pngs, "a study writes at least one figure"
    assert all(p.stat().st_size > 1000 for p in pngs)
    nb = json.loads((out / path.name).read_text())
    outputs = [o for c in nb["cells"] if c["cell_type"] == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join("".join(o.get("text", "")) for o in outputs if o.get("output_type") == "stream")
    assert "LAPJAX_SMALL=1" in text, "the kernel ran scaled down"
    assert any("image/png" in o.get("data", {}) for o in outputs), "figures shown inline"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_notebook_has_full_scale_outputs(path):
    """The committed file is an executed full-scale run: every code cell ran in order,
    no errors, figures embedded, and the kernel was not scaled down."""
    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert code
    counts = [c.get("execution_count") for c in code]
    assert all(isinstance(n, int) for n in counts), "every code cell was executed"
    assert counts == sorted(counts), "cells were executed top to bottom"
    outputs = [o for c in code for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "the notebook shows figures"
    text = "".join("".join(o.get("text", "")) for o in outputs if o.get("output_type") == "stream")
    assert "LAPJAX_SMALL=0" in text, "committed from a full-scale run"


# ------------------------------------------------ the notebooks' curve helpers (lapjax.report.plotting)


def test_moving_average_is_the_trailing_mean():
    import numpy as np

    from lapjax.report.plotting import moving_average

    x = np.random.default_rng(0).normal(size=37)
    for w in (1, 2, 5, 40):
        ref = [x[max(0, i - w + 1):i + 1].mean() for i in range(x.size)]
        np.testing.assert_allclose(moving_average(x, w), ref, rtol=1e-12)


def test_seed_band_draws_the_centre_and_the_min_max_band():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from scipy import stats as sps

    from lapjax.report.plotting import seed_band

    y = np.random.default_rng(1).uniform(size=(5, 9))
    x = np.arange(9)
    for center, ref in (("mean", y.mean(0)), ("median", np.median(y, 0)),
                        ("iqm", sps.trim_mean(y, 0.25, axis=0))):
        fig, ax = plt.subplots()
        line = seed_band(ax, x, [list(r) + [9.0] * k for k, r in enumerate(y)], center=center)
        np.testing.assert_allclose(line.get_ydata(), ref, rtol=1e-12)  # truncated to 9 points
        band = ax.collections[0].get_paths()[0].vertices
        assert np.isclose(band[:, 1].min(), y.min()) and np.isclose(band[:, 1].max(), y.max())
        plt.close(fig)
