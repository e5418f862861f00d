"""Bad input across ``plan``, ``train``, ``sweep`` (sweep files), ``evaluate`` and ``render``:
exit code 2, exactly one line on stderr naming the value, no traceback, nothing on stdout.

Every case is refused at the boundary, before anything is compiled, trained or written.
The allowed ranges are documented in docs/INPUTS.md.
"""

import pytest

from lapjax.cli import main

SWEEP_SET_3 = 'preset = "fast"\nset = 3\n'
SWEEP_GRID_3 = 'preset = "fast"\ngrid = 3\n'
SWEEP_BAD_GRID = 'preset = "fast"\n[grid]\nactor_lr = [1e-3, -1.0]\n'
SWEEP_BAD_HOLD = 'preset = "fast"\n[grid]\n"env.hold_steps" = [1, 0]\n'
SWEEP_NOT_TOML = 'preset = \n'
SWEEP_SEEDS = 'preset = "fast"\nseeds = "two"\n'
SWEEP_PRESET = 'preset = 3\n'
SWEEP_GRID = 'preset = "fast"\n[grid]\nactor_lr = [1e-3, 3e-4]\n'
SWEEP_NO_PRESET = 'seeds = 2\n'
SWEEP_UNKNOWN_PRESET = 'preset = "nope"\n'
SWEEP_TOP_KEY = 'preset = "fast"\nlr = 3\n'
SWEEP_STATIC_IN_GRID = 'preset = "fast"\n[grid]\nhidden = [8, 16]\n'
SWEEP_UNKNOWN_GRID = 'preset = "fast"\n[grid]\nnosuch = [1, 2]\n'
SWEEP_EMPTY_GRID = 'preset = "fast"\n[grid]\nactor_lr = []\n'
SWEEP_NUMERIC_STATIC = 'preset = "fast"\n[static]\nactor_lr = [1e-3, 3e-4]\n'
SWEEP_EMPTY_STATIC = 'preset = "fast"\n[static]\nhidden = []\n'
SWEEP_UNKNOWN_STATIC = 'preset = "fast"\n[static]\nnosuch = [1, 2]\n'
SWEEP_SEEDS_STATIC = 'preset = "fast"\n[static]\nseeds = [1, 2]\n'
SWEEP_REPEATED_STATIC = 'preset = "fast"\n[static]\nhidden = [[8], [8]]\n'
SWEEP_BAD_STATIC = 'preset = "fast"\n[static]\ndescriptor = ["fine", "nope"]\n'
SWEEP_TWO_TABLES = 'preset = "fast"\n[set]\nactor_lr = 1e-3\n[grid]\nactor_lr = [1e-3]\n'
SWEEP_UNKNOWN_SET = 'preset = "fast"\n[set]\nnosuch = 1\n'

# (argv, text the one line must contain); {tmp} is a fresh directory, {sweep:NAME} a
# sweep file with the body NAME above, {file} an existing plain file
CASES = [
    # ---------------------------------------------------------------- plan
    (["plan", "--plot", "/nonexistent/x.png"], "--plot: got '/nonexistent/x.png'"),
    (["plan", "--plot", "{tmp}/x.txt"], "--plot"),
    (["plan", "--z5", "-1"], "--z5: got -1"),
    (["plan", "--z5", "0.01"], "z5: got 0.01 m, allowed between the lesion"),  # z = 0.03
    (["plan", "--h", "1e6"], "--h: got 1e+06"),
    (["plan", "--h", "0"], "--h: got 0"),
    (["plan", "--a-p", "1e40"], "--a-p: got 1e+40"),
    (["plan", "--a-p", "-0.1"], "--a-p: got -0.1"),
    (["plan", "--b-p", "0.001"], "--b-p: got 0.001"),
    (["plan", "--gas-volume", "1"], "--gas-volume: got 1 m³"),
    (["plan", "--gas-volume", "0"], "--gas-volume: got 0 m³"),
    (["plan", "--a2", "inf"], "--a2: got inf"),
    (["plan", "--d7-max", "50"], "--d7-max: got 50"),
    (["plan", "--base", "1e9", "0"], "--base: got 1e+09"),
    (["plan", "--x-min", "nan"], "--x-min: got nan"),
    (["plan", "--normal", "0", "0", "0"], "normal"),
    (["plan", "--n-azimuth", "3"], "--n-azimuth: got 3"),
    (["plan", "--lesion", "0.3", "0", "0.05"], "outside the abdomen"),
    (["plan", "--alpha-deg", "95"], "--alpha-deg: got 95"),
    # ---------------------------------------------------------------- train / sweep
    (["train", "--set", "actor_lr=[1e-3,1e-4]", "--out", "{tmp}/r"], "actor_lr: got [0.001, 0.0001]"),
    (["train", "--set", "seed_offset=8589934592", "--out", "{tmp}/r"], "seed_offset: got 8589934592"),
    (["train", "--set", "seed_offset=4294967295", "--seeds", "2", "--out", "{tmp}/r"],
     "seed_offset: got 4294967295"),
    (["train", "--set", "lesion_seed=4294967296", "--out", "{tmp}/r"], "lesion_seed: got 4294967296"),
    (["train", "--set", "batch_size=1000", "--set", "buffer_size=500", "--out", "{tmp}/r"],
     "batch_size: got 1000"),
    (["train", "--set", "env.hold_steps=-1", "--out", "{tmp}/r"], "env.hold_steps: got -1"),
    (["train", "--set", "env.hold_steps=1.5", "--out", "{tmp}/r"], "env.hold_steps: got 1.5"),
    (["train", "--set", "env.max_step=-1", "--out", "{tmp}/r"], "env.max_step: got -1"),
    (["train", "--set", "env.tol_tip=0", "--out", "{tmp}/r"], "env.tol_tip: got 0"),
    (["train", "--set", "env.lesion_low=5.0", "--out", "{tmp}/r"], "env.lesion_low"),
    (["train", "--set", "env.lesion_high=0.5", "--out", "{tmp}/r"],
     "env.lesion_high: got 0.5, allowed a box inside the abdomen"),
    (["train", "--set", "env.init_low=4", "--out", "{tmp}/r"], "env.init_low: got 4"),
    (["train", "--set", "env.shaping_gamma=2", "--out", "{tmp}/r"], "env.shaping_gamma: got 2"),
    (["train", "--set", "env.lesion_low=(0,0,0)", "--out", "{tmp}/r"], "env.lesion_low: got (0, 0, 0)"),
    (["train", "--set", "total_steps=0", "--out", "{tmp}/r"], "total_steps: got 0"),
    (["train", "--total-steps", "10000000000000", "--out", "{tmp}/r"], "total_steps: got 10000000000000"),
    (["train", "--set", "hidden=(0,)", "--out", "{tmp}/r"], "hidden: got (0,)"),
    (["train", "--set", "gamma=nan", "--out", "{tmp}/r"], "gamma"),
    (["train", "--set", "noset", "--out", "{tmp}/r"], "--set: got 'noset'"),
    (["train", "--out", "{file}"], "--out: got"),
    (["train", "--resume", "--out", "{tmp}"], "no run.json"),
    # ---------------------------------------------------------------- sweep files
    (["sweep", "{sweep:SWEEP_SET_3}", "--out", "{tmp}/r"], "set: got 3, allowed a table"),
    (["sweep", "{sweep:SWEEP_GRID_3}", "--out", "{tmp}/r"], "grid: got 3, allowed a table"),
    (["sweep", "{sweep:SWEEP_BAD_GRID}", "--out", "{tmp}/r"], "actor_lr: got -1.0"),
    (["sweep", "{sweep:SWEEP_BAD_HOLD}", "--out", "{tmp}/r"], "env.hold_steps: got 0"),
    (["sweep", "{sweep:SWEEP_NOT_TOML}", "--out", "{tmp}/r"], "not valid TOML"),
    (["sweep", "{sweep:SWEEP_SEEDS}", "--out", "{tmp}/r"], "seeds: got 'two'"),
    (["sweep", "{sweep:SWEEP_PRESET}", "--out", "{tmp}/r"], "preset: got 3"),
    (["sweep", "{sweep:SWEEP_NO_PRESET}", "--out", "{tmp}/r"], "preset: missing"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_PRESET}", "--out", "{tmp}/r"], "preset: got 'nope'"),
    (["sweep", "{sweep:SWEEP_TOP_KEY}", "--out", "{tmp}/r"], "lr: unknown key"),
    (["sweep", "{sweep:SWEEP_STATIC_IN_GRID}", "--out", "{tmp}/r"], "[grid] hidden: got a static key"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_GRID}", "--out", "{tmp}/r"], "[grid] nosuch: unknown key"),
    (["sweep", "{sweep:SWEEP_EMPTY_GRID}", "--out", "{tmp}/r"], "[grid] actor_lr: got []"),
    (["sweep", "{sweep:SWEEP_NUMERIC_STATIC}", "--out", "{tmp}/r"],
     "[static] actor_lr: got a numeric hyperparameter"),
    (["sweep", "{sweep:SWEEP_EMPTY_STATIC}", "--out", "{tmp}/r"], "[static] hidden: got []"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_STATIC}", "--out", "{tmp}/r"], "[static] nosuch: unknown key"),
    (["sweep", "{sweep:SWEEP_SEEDS_STATIC}", "--out", "{tmp}/r"], "[static] seeds"),
    (["sweep", "{sweep:SWEEP_REPEATED_STATIC}", "--out", "{tmp}/r"], "allowed distinct choices"),
    (["sweep", "{sweep:SWEEP_BAD_STATIC}", "--out", "{tmp}/r"], "descriptor: got 'nope'"),
    (["sweep", "{sweep:SWEEP_TWO_TABLES}", "--out", "{tmp}/r"], "actor_lr: got it in both [set] and [grid]"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_SET}", "--out", "{tmp}/r"], "unknown key 'nosuch'"),
    (["sweep", "{tmp}", "--out", "{tmp}/r"], "FILE: got"),
    (["sweep", "/nonexistent.toml", "--out", "{tmp}/r"], "no such file"),
    (["sweep", "{sweep:SWEEP_GRID}"], "--out"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{file}"], "--out: got"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "h:1"], "only some"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "nohost",
      "--num-processes", "2", "--process-id", "0"], "--coordinator: got 'nohost'"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "127.0.0.1:1",
      "--num-processes", "2", "--process-id", "2"], "--process-id: got 2"),
    # ---------------------------------------------------------------- evaluate
    (["evaluate", "--run", "/nonexistent"], "no run.json"),
    (["evaluate", "--run", "{file}"], "no run.json"),
    (["evaluate", "--run", "/nonexistent", "--n", "0"], "--n: got 0"),
    (["evaluate", "--run", "/nonexistent", "--lesion-seed", "-1"], "--lesion-seed: got -1"),
    (["evaluate", "--run", "/nonexistent", "--lesion-seed", "4294967296"],
     "--lesion-seed: got 4294967296"),
    # ---------------------------------------------------------------- render
    (["render", "--out", "/nonexistent/d/x.gif"], "--out: got '/nonexistent/d/x.gif'"),
    (["render", "--out", "x.png"], "--out: got 'x.png'"),
    (["render", "--png", "x.xyz"], "--png: got 'x.xyz'"),
    (["render", "--png", "/nonexistent/d/x.png"], "--png: got '/nonexistent/d/x.png'"),
    (["render", "--seed", "-1"], "--seed: got -1"),
    (["render", "--seed", "4294967296"], "--seed: got 4294967296"),
    (["render", "--policy", "nope"], "--policy: got 'nope'"),
    (["render", "--max-steps", "0"], "--max-steps: got 0"),
    (["render", "--run", "/nonexistent"], "--run: got '/nonexistent'"),
]


def _expand(argv, tmp_path):
    out = []
    for a in argv:
        if a.startswith("{sweep:"):
            name = a[len("{sweep:"):-1]
            p = tmp_path / f"{name}.toml"
            p.write_text(globals()[name])
            a = str(p)
        elif "{file}" in a:
            p = tmp_path / "plain.txt"
            p.write_text("not a run\n")
            a = str(p)
        out.append(a.replace("{tmp}", str(tmp_path)))
    return out


class Accepted(Exception):
    """Raised where an accepted input would start real work (training, writing a GIF)."""


@pytest.fixture(autouse=True)
def _no_real_work(monkeypatch):
    from lapjax import driver, render, sweep, training

    def refuse(*a, **k):
        raise Accepted("the bad input was accepted")

    monkeypatch.setattr(training, "run_training", refuse)
    monkeypatch.setattr(driver, "run_training", refuse)
    monkeypatch.setattr(sweep, "run_sweep", refuse)
    monkeypatch.setattr(render, "save_episode_gif", refuse)
    monkeypatch.setattr(render, "save_state_figure", refuse)


@pytest.mark.parametrize("argv, needle", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_input_exits_2_with_one_line(argv, needle, tmp_path, capsys):
    argv = _expand(argv, tmp_path)
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors exit 2 the same way
        code = e.code
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert code == 2, cap.err
    assert "Traceback" not in cap.err
    assert len(lines) == 1, cap.err
    assert needle.replace("{tmp}", str(tmp_path)) in lines[0], lines[0]
    assert lines[0].startswith(f"lapjax {argv[0]}: error: ")
    assert cap.out == ""  # refused before printing anything (plan: before its report)
    assert not (tmp_path / "r").exists()  # train: nothing written


def test_bad_input_in_a_fresh_process_has_no_traceback(tmp_path):
    """The same contract through the installed entry point (stderr of a new process)."""
    import subprocess
    import sys

    for argv, needle in [(["plan", "--plot", "/nonexistent/x.png"], "--plot"),
                         (["train", "--set", "seed_offset=8589934592", "--out", str(tmp_path / "r")],
                          "seed_offset")]:
        p = subprocess.run([sys.executable, "-m", "lapjax", *argv], capture_output=True,
                           text=True, timeout=300)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
        assert len(lines) == 1 and needle in lines[0] and p.stdout == "", p.stderr


def test_good_env_values_are_accepted():
    """The range rules do not refuse sensible settings (the defaults' neighbours)."""
    from lapjax import presets

    for good in ({"env.lesion_high": 0.07}, {"env.lesion_low": 0.0}, {"env.hold_steps": 50},
                 {"env.max_step": 0.1}, {"seed_offset": 2**32 - 1, "seeds": 1},
                 {"batch_size": 500, "buffer_size": 500}, {"env.init_low": -1.0}):
        presets.apply_overrides(presets.preset("fast"), good)
