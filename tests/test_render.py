"""Rendering: a still and a GIF with the right number of frames; the CLI end to end."""

import jax
import jax.numpy as jnp
import pytest
from PIL import Image

from lapjax.env import render
from lapjax.model.baseline import ik_action, rollout
from lapjax.cli import main
from lapjax.env.laparoscope import LaparoscopeEnv, task_from_points


def test_still_and_gif(tmp_path):
    env = LaparoscopeEnv()
    task = task_from_points((0.22, 0.22, 0.15), (0.23, -0.02), (0.10, 0.0, 0.15), (0.02, 0.03, 0.05))
    s0 = env.task_state(env.params, task, task.q_target[0] - jnp.array([0.2, 0.0, 0.1]))
    _, states = rollout(env, env.params, s0, ik_action, 4, keep_states=True)
    frames = [s0] + render.episode_states(states, 4)
    render.save_state_figure(s0, env.params, str(tmp_path / "s.png"), title="start")
    n = render.save_episode_gif(frames, env.params, str(tmp_path / "e.gif"), fps=10, label="ik")
    assert n == 5 and (tmp_path / "s.png").stat().st_size > 0
    with Image.open(tmp_path / "e.gif") as im:
        assert im.n_frames == 5


def test_cli_render_ik(tmp_path, capsys):
    out = tmp_path / "episode.gif"
    assert main(["render", "--policy", "ik", "--out", str(out), "--max-steps", "70", "--every", "4"]) == 0
    assert "ik: completed in" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.n_frames >= 2


@pytest.mark.parametrize("argv, flag", [
    (["render", "--policy", "nope"], "--policy"),
    (["render", "--out", "x.mp4"], "--out"),
    (["render", "--max-steps", "0"], "--max-steps"),
    (["render", "--run", "/nonexistent/run"], "--run"),
])
def test_cli_render_bad_input(argv, flag, capsys):
    assert main(argv) == 2
    assert flag in capsys.readouterr().err
