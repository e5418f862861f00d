"""What ``lapjax train`` shows and writes around the chunks: the progress bar counts the
env steps of all its runs against the total of all runs, and summary.json is written
through a rename (never a half-written file)."""

import pathlib

import pytest

from lapjax.runs import driver
from lapjax.train.program import budget
from tiny_run import tiny_settings


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import lapjax.runs.progress as progress

    bars = []

    class Recorder:
        def __init__(self, total, initial=0, desc="", enabled=True):
            self.total, self.initial, self.steps = total, initial, 0
            bars.append(self)

        def chunk(self, info):
            self.steps += info["env_steps"]

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            pass

    written = []
    write_text = pathlib.Path.write_text

    def guarded(self, *a, **kw):
        written.append(self.name)
        return write_text(self, *a, **kw)

    mp = pytest.MonkeyPatch()
    mp.setattr(progress, "Progress", Recorder)
    mp.setattr(pathlib.Path, "write_text", guarded)
    settings = tiny_settings()
    out = tmp_path_factory.mktemp("bar")
    try:
        summary = driver.run_training(settings, {}, out, progress=True, plot=False)
    finally:
        mp.undo()
    return settings, out, summary, bars, written


def test_the_bar_counts_every_runs_env_steps_against_their_total(trained):
    settings, _, summary, bars, _ = trained
    (bar,) = bars
    runs = summary["n_runs"]
    assert runs == settings["seeds"] == 2
    assert bar.total == runs * budget(settings).env_steps
    assert bar.initial == 0 and bar.steps == bar.total  # full at the end, not 2x over


def test_summary_json_is_written_through_a_rename(trained):
    _, out, summary, _, written = trained
    assert "summary.json" not in written  # never written in place
    assert "summary.json.tmp" in written
    assert (out / "summary.json").is_file() and not (out / "summary.json.tmp").exists()
