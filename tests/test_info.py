"""``lapjax info --json`` parses and names the backend; the CUDA extra resolves."""

import json
import os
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
    assert info["matmul_precision"] == "default"


def test_matmul_precision_flag_and_env_are_in_force():
    cmd = [sys.executable, "-m", "lapjax.cli", "info", "--json"]
    for argv, env, want in ((["--matmul-precision", "highest"], {}, "highest"),
                            ([], {"JAX_DEFAULT_MATMUL_PRECISION": "high"}, "high"),
                            (["--matmul-precision", "highest"],
                             {"JAX_DEFAULT_MATMUL_PRECISION": "high"}, "highest")):
        res = subprocess.run(cmd[:3] + argv + cmd[3:], capture_output=True, text=True,
                             timeout=120, env={**os.environ, **env})
        assert res.returncode == 0, res.stderr
        assert json.loads(res.stdout)["matmul_precision"] == want
    bad = subprocess.run(cmd[:3] + ["--matmul-precision", "fastest", "info"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--matmul-precision" in bad.stderr


def test_matmul_precision_changes_a_jitted_matmul_on_this_backend():
    # the setting reaches jitted code: it is part of the compiled program's key
    import jax.numpy as jnp

    from lapjax.cli import apply_matmul_precision

    x = jnp.ones((4, 4))
    f = jax.jit(lambda a: a @ a)
    old = jax.config.jax_default_matmul_precision
    try:
        apply_matmul_precision("highest")
        hi = f.lower(x).as_text()
        apply_matmul_precision("default")
        de = f.lower(x).as_text()
    finally:
        jax.config.update("jax_default_matmul_precision", old)
    assert "HIGHEST" in hi and "HIGHEST" not in de


def test_cuda_extra_pins_the_same_jax():
    py = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    deps = py["project"]["dependencies"]
    jax_pin = next(d for d in deps if d.startswith("jax=="))
    extra = py["project"]["optional-dependencies"]["cuda12"]
    assert extra == [f"jax[cuda12]=={jax_pin.split('==')[1]}"]


def test_info_names_the_compilation_cache_in_force(tmp_path):
    import os

    for value, want in ((str(tmp_path / "xla"), str(tmp_path / "xla")), ("0", None)):
        env = {**os.environ, "LAPJAX_COMPILATION_CACHE": value}
        res = subprocess.run([sys.executable, "-m", "lapjax", "info", "--json"],
                             capture_output=True, text=True, timeout=120, env=env)
        assert res.returncode == 0, res.stderr
        assert json.loads(res.stdout)["compilation_cache"] == want
