"""The CLI's persistent compilation cache (``lapjax.cli.enable_compilation_cache``)."""

import json
import os
import subprocess
import sys
from pathlib import Path

from lapjax import cli


def test_cache_dir_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("LAPJAX_COMPILATION_CACHE", raising=False)
    assert cli.compilation_cache_dir() == cli.DEFAULT_CACHE
    for off in ("0", "off", "False", " no "):
        monkeypatch.setenv("LAPJAX_COMPILATION_CACHE", off)
        assert cli.compilation_cache_dir() is None
    monkeypatch.setenv("LAPJAX_COMPILATION_CACHE", str(tmp_path / "xla"))
    assert cli.compilation_cache_dir() == tmp_path / "xla"


def test_a_directory_that_cannot_be_made_turns_the_cache_off(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert cli.enable_compilation_cache(blocker / "xla") is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lapjax: compilation cache off (")


def _plan(cache) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    env["LAPJAX_COMPILATION_CACHE"] = str(cache)
    return subprocess.run([sys.executable, "-m", "lapjax", "plan", "--preset", "paper", "--json"],
                          capture_output=True, text=True, timeout=300, env=env)


def test_a_second_run_reads_the_cache_and_gives_the_same_result(tmp_path):
    cache = tmp_path / "xla"
    first = _plan(cache)
    assert first.returncode == 0, first.stderr
    entries = sorted(p.name for p in cache.iterdir())
    assert entries, "the first run wrote its compiled programs"
    second = _plan(cache)
    assert second.returncode == 0, second.stderr
    assert json.loads(second.stdout) == json.loads(first.stdout)
    assert "version compatibility" not in second.stderr, "XLA's cache-hit warning is quiet"
    assert sorted(p.name for p in cache.iterdir()) == entries, "nothing new was compiled"
    off = _plan("0")
    assert off.returncode == 0, off.stderr
    assert json.loads(off.stdout) == json.loads(first.stdout)
    assert not Path("0").exists()


def test_an_entry_without_its_access_time_does_not_stop_the_cache_growing(tmp_path):
    """A ``KEY-cache`` file without its ``KEY-atime`` (an old entry, or one of a killed
    process) made jax 0.9.2 refuse every later write when the cache has a size limit;
    the CLI gives it an access time first, so the run writes its programs."""
    cache = tmp_path / "xla"
    cache.mkdir()
    (cache / "jit_old-0123-cache").write_bytes(b"an entry of an earlier run")
    run = _plan(cache)
    assert run.returncode == 0, run.stderr
    assert "Error writing persistent compilation cache" not in run.stderr
    written = {p.name for p in cache.glob("*-cache")} - {"jit_old-0123-cache"}
    assert written, "the run wrote its compiled programs"
    assert (cache / "jit_old-0123-atime").exists()
    assert all((cache / (n[: -len("-cache")] + "-atime")).exists() for n in written)
