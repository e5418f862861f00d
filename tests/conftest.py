import os
import tempfile

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
# one compilation cache for the whole suite (its subprocesses and both xdist workers), not
# the user's ~/.cache: the many CLI runs of the same tiny programs compile each once
os.environ.setdefault("LAPJAX_COMPILATION_CACHE",
                      os.path.join(tempfile.gettempdir(), f"lapjax-test-xla-{os.getuid()}"))

from hypothesis import settings  # noqa: E402

from lapjax.cli import enable_compilation_cache  # noqa: E402

enable_compilation_cache()  # the tests that train in-process share it too

settings.register_profile("ci", max_examples=25, deadline=None, derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# The longest test files first (measured serially: each takes minutes, mostly compiling),
# so that `make test`'s two xdist workers (--dist loadfile) start them at once instead of
# one of them running last on its own; the order inside a file is kept.
_LONGEST_FIRST = [
    "test_bench_sample_efficiency.py", "test_gpu_script.py", "test_notebooks.py",
    "test_checkpoint.py", "test_signals.py", "test_sweep.py", "test_sweep_multiprocess.py",
    "test_json_output.py", "test_batch_invariance.py", "test_resume_families.py",
    "test_tracking.py", "test_readme.py", "test_diverge.py", "test_train_horizon.py",
]


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
