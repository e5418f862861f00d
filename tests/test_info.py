"""``lapjax info --json`` parses and names the backend; the CUDA extra resolves."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import jax


def test_info_json_names_backend_and_devices():
    res = subprocess.run([sys.executable, "-m", "lapjax.cli", "info", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["backend"] == jax.default_backend() == "cpu"
    assert info["device_count"] == len(info["devices"]) >= 1
    assert info["versions"]["jax"] == jax.__version__
    for k in ("jaxlib", "brax", "flax", "optax", "orbax-checkpoint"):
        assert info["versions"][k]
    assert info["process_count"] == 1 and info["process_index"] == 0


def test_cuda_extra_pins_the_same_jax():
    py = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    deps = py["project"]["dependencies"]
    jax_pin = next(d for d in deps if d.startswith("jax=="))
    extra = py["project"]["optional-dependencies"]["cuda12"]
    assert extra == [f"jax[cuda12]=={jax_pin.split('==')[1]}"]
