"""Bad input across ``plan``, ``train``, ``sweep`` (sweep files), ``evaluate``, ``render``,
``demo`` and ``bench``: exit code 2, exactly one line on stderr naming the value, no
traceback, nothing on stdout.

Every case is refused at the boundary, before anything is compiled, trained or written.
The allowed ranges are documented in docs/INPUTS.md.
"""

import pytest

from lapjax.cli import main
from lapjax.train import presets

SWEEP_SET_3 = 'preset = "fast"\nset = 3\n'
SWEEP_GRID_3 = 'preset = "fast"\ngrid = 3\n'
SWEEP_BAD_GRID = 'preset = "fast"\n[grid]\nactor_lr = [1e-3, -1.0]\n'
SWEEP_BAD_HOLD = 'preset = "fast"\n[grid]\n"env.hold_steps" = [1, 0]\n'
SWEEP_NOT_TOML = 'preset = \n'
SWEEP_TEST_LESIONS = 'preset = "fast"\n[set]\nlesion_seed = 2\n'
SWEEP_TEST_SEEDS = 'preset = "fast"\nseeds = 5\n[set]\nseed_offset = 998\n'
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
SWEEP_SEEDS_TWICE = 'preset = "fast"\nseeds = 2\n[set]\nseeds = 3\n'
SWEEP_SEEDS_0 = 'preset = "fast"\nseeds = 0\n'
SWEEP_SET_LIST = 'preset = "fast"\n[set]\nactor_lr = [1e-3, 1e-4]\n'
SWEEP_SET_TWICE = 'preset = "fast"\n[set]\ntau = 0.1\ntau = 0.2\n'
SWEEP_BAD_SET = 'preset = "fast"\n[set]\ntau = 0\n'
SWEEP_GRID_TEXT = 'preset = "fast"\n[grid]\nactor_lr = ["a"]\n'


def _train(*sets: str, preset: str | None = None) -> list[str]:
    """``lapjax train [--preset P] --set S ... --out {tmp}/r``."""
    return (["train"] + (["--preset", preset] if preset else [])
            + [a for s in sets for a in ("--set", s)] + ["--out", "{tmp}/r"])


_SE = ["bench", "sample-efficiency", "--out", "{tmp}/r"]  # an accepted input would write there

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
    (["plan", "--alpha-deg", "0"], "--alpha-deg: got 0"),
    (["plan", "--a3", "2"], "--a3: got 2 m"),
    (["plan", "--a4", "0"], "--a4: got 0 m"),
    (["plan", "--a2", "0.05", "--a3", "0.3", "--a4", "0.2"],
     "links a2, a3, a4: got 0.05, 0.3, 0.2 m, allowed links with a crank"),
    (["plan", "--d7-max", "0.05"], "d7_max: got 0.05 m, allowed > the viewing distance d_min"),
    (["plan", "--z5", "0.5"], "z5: got 0.5 m, allowed between the lesion"),  # c_p = 0.227
    (["plan", "--base", "0", "0"], "base P_b (x, y): got (0, 0) m, allowed outside"),
    (["plan", "--base", "0.2", "0", "--x-min", "0.3"], "base x: got 0.2 m, allowed x > x_min = 0.3"),
    (["plan", "--x-min", "6"], "--x-min: got 6 m"),
    (["plan", "--lesion", "nan", "0", "0.05"], "lesion: got [nan, 0.0, 0.05], allowed finite"),
    (["plan", "--lesion", "0", "0", "-0.01"], "lesion: got (0.0, 0.0, -0.01) m, allowed z >= 0"),
    (["plan", "--normal", "nan", "0", "1"], "--normal: got nan 0 1"),
    (["plan", "--n-azimuth", "100001"], "--n-azimuth: got 100001"),
    (["plan", "--matmul-precision", "nope"], "--matmul-precision"),  # argparse's own error
    # ---------------------------------------------------------------- train / sweep
    (["train", "--set", "actor_lr=[1e-3,1e-4]", "--out", "{tmp}/r"], "actor_lr: got [0.001, 0.0001]"),
    (["train", "--set", "seed_offset=8589934592", "--out", "{tmp}/r"], "seed_offset: got 8589934592"),
    (["train", "--set", "seed_offset=4294967295", "--seeds", "2", "--out", "{tmp}/r"],
     "seed_offset: got 4294967295"),
    (["train", "--set", "lesion_seed=4294967296", "--out", "{tmp}/r"], "lesion_seed: got 4294967296"),
    # the test split is sealed (lapjax.train.splits): only `bench sample-efficiency --split test`
    (["train", "--set", "lesion_seed=2", "--out", "{tmp}/r"], "got lesion seed 2, allowed any other (it is the sealed test"),
    (["train", "--set", "seed_offset=1009", "--out", "{tmp}/r"],
     "got training seeds 1009..1009, allowed seeds outside 1000..1009 (the sealed"),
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
    # integer counts: >= 1, >= 0, an integer, <= 2**31 - 1
    *[(_train(f"{k}=0"), f"{k}: got 0, allowed >= 1")
      for k in ("episode_length", "num_envs", "batch_size", "buffer_size", "updates_per_iter",
                "update_every", "chunk_steps", "seeds", "eval_n", "eval_every", "policy_delay",
                "n_step")],
    *[(_train(f"{k}=-1"), f"{k}: got -1, allowed >= 0")
      for k in ("action_layer", "warmup_steps", "task_pool", "lesion_seed", "seed_offset")],
    (_train("num_envs=1.5"), "num_envs: got 1.5, allowed an integer"),
    (_train("eval_every=2147483648"), "eval_every: got 2147483648, allowed <= 2147483647"),
    (["train", "--seeds", "0", "--out", "{tmp}/r"], "--seeds: got 0"),
    (_train("buffer_size=8"),  # the default preset, fast: its own env count
     f"buffer_size: got 8, allowed >= num_envs ({presets.FAST['num_envs']})"),
    (_train("buffer_size=1000", preset="efficient"),
     "buffer_size: got 1000, allowed >= (2 * episode_length + 1) * num_envs = 19216"),
    (_train("action_layer=3"), "action_layer: got 3, allowed 0..2 (len(hidden))"),
    (_train("n_step=3"), "n_step: got 3 with replay 'ring', allowed 1 unless replay = her"),
    (_train("n_step=601", preset="efficient"), "n_step: got 601, allowed 1 .. episode_length (600)"),
    (_train("hidden=[]"), "hidden: got [], allowed a list of positive integers"),
    (_train("hidden=true"), "hidden: got True, allowed a list of positive integers"),
    # booleans and choices
    (_train("td3=3"), "td3: got 3, allowed true or false"),
    (_train("batch_norm=1"), "batch_norm: got 1, allowed true or false"),
    (_train("layer_norm=yes"), "layer_norm: got 'yes', allowed true or false"),
    (_train("action_smoothing=0"), "action_smoothing: got 0, allowed true or false"),
    (_train("action_smoothing=true", "batch_norm=true"),
     "action_smoothing: got true with batch_norm = true, allowed true only with batch_norm = false"),
    (_train("exploration=nope"), "exploration: got 'nope', allowed eps, gaussian, ou"),
    (_train("replay=nope"), "replay: got 'nope', allowed brax, ring, her"),
    (_train("init=nope"), "init: got 'nope', allowed paper, lecun"),
    (_train("eval_actor=nope"), "eval_actor: got 'nope', allowed online, target"),
    (["train", "--descriptor", "nope", "--out", "{tmp}/r"], "--descriptor: got 'nope', allowed "),
    (["train", "--reward", "nope", "--out", "{tmp}/r"], "--reward: got 'nope', allowed "),
    (_train("descriptor=3"), "descriptor: got 3, allowed a name"),
    (["train", "--preset", "nope", "--out", "{tmp}/r"], "--preset: got 'nope'"),
    (_train("nosuch=1"), "--set: got unknown key 'nosuch', allowed "),
    # numeric hyperparameters
    (_train("actor_lr=abc"), "actor_lr: got 'abc', allowed a finite number"),
    *[(_train(f"{k}=0"), f"{k}: got 0, allowed > 0")
      for k in ("actor_lr", "critic_lr", "target_noise_clip", "tau")],
    (_train("tau=1.5"), "tau: got 1.5, allowed 0..1"),
    (_train("gamma=1"), "gamma: got 1, allowed 0 <= gamma < 1"),
    (_train("gamma=-0.5"), "gamma: got -0.5, allowed 0 <= gamma < 1"),
    *[(_train(f"{k}=-1"), f"{k}: got -1, allowed >= 0")
      for k in ("critic_l1", "critic_l2", "actor_l2", "eps_decay_episodes", "noise_std",
                "target_noise", "smooth_sigma", "smooth_temporal", "smooth_spatial")],
    (_train("smooth_temporal=0.5"), "smooth_temporal: got 0.5, allowed 0 unless action_smoothing = true"),
    (_train("smooth_spatial=0.1"), "smooth_spatial: got 0.1, allowed 0 unless action_smoothing = true"),
    *[(_train(f"{k}={v}"), f"{k}: got {v}, allowed 0..1")
      for k, v in (("eps_start", 1.5), ("eps_end", -0.1), ("lr_final", 2), ("noise_final", -1),
                   ("her_ratio", 1.5))],
    (_train("ou_theta=0"), "ou_theta: got 0, allowed 0 < ou_theta <= 1"),
    (_train("ou_theta=1.5"), "ou_theta: got 1.5, allowed 0 < ou_theta <= 1"),
    # env.<field>
    (_train("env.nosuch=1"), "env.nosuch: got an unknown env field, allowed env.<"),
    (_train("env.success_bonus=1e999"), "env.success_bonus: got inf, allowed a finite number"),
    (_train("env.hold_steps=601"), "env.hold_steps: got 601, allowed an integer 1..episode_length (600)"),
    (_train("env.hold_steps=2", preset="efficient"), "env.hold_steps: got 2.0, allowed 1 with replay 'her'"),
    (_train("env.max_step=4"), "env.max_step: got 4, allowed 0 < max_step <= 3.14159"),
    (_train("env.tol_fixed_point=2"), "env.tol_fixed_point: got 2, allowed 0 < tol_fixed_point <= 1"),
    (_train("env.init_high=-4"), "env.init_high: got -4, allowed -pi..pi"),
    (_train("env.init_low=0.5", "env.init_high=0.2"), "env.init_low: got 0.5, allowed < env.init_high (0.2)"),
    (_train("env.lesion_low=-0.01"), "env.lesion_low: got -0.01, allowed a box at z >= 0"),
    (_train("env.step_cost=-1"), "env.step_cost: got -1, allowed >= 0"),
    (_train("env.action_cost=-0.5"), "env.action_cost: got -0.5, allowed >= 0"),
    # ---------------------------------------------------------------- sweep files
    (["sweep", "{sweep:SWEEP_SET_3}", "--out", "{tmp}/r"], "set: got 3, allowed a table"),
    (["sweep", "{sweep:SWEEP_GRID_3}", "--out", "{tmp}/r"], "grid: got 3, allowed a table"),
    (["sweep", "{sweep:SWEEP_BAD_GRID}", "--out", "{tmp}/r"], "actor_lr: got -1.0"),
    (["sweep", "{sweep:SWEEP_BAD_HOLD}", "--out", "{tmp}/r"], "env.hold_steps: got 0"),
    (["sweep", "{sweep:SWEEP_NOT_TOML}", "--out", "{tmp}/r"], "not valid TOML"),
    (["sweep", "{sweep:SWEEP_TEST_LESIONS}", "--out", "{tmp}/r"], "got lesion seed 2, allowed any other"),
    (["sweep", "{sweep:SWEEP_TEST_SEEDS}", "--out", "{tmp}/r"], "got training seeds 998..1002, allowed seeds outside"),
    (["sweep", "{sweep:SWEEP_SEEDS}", "--out", "{tmp}/r"], "seeds: got 'two'"),
    (["sweep", "{sweep:SWEEP_PRESET}", "--out", "{tmp}/r"], "preset: got 3"),
    (["sweep", "{sweep:SWEEP_NO_PRESET}", "--out", "{tmp}/r"], "preset: got no value"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_PRESET}", "--out", "{tmp}/r"], "preset: got 'nope'"),
    (["sweep", "{sweep:SWEEP_TOP_KEY}", "--out", "{tmp}/r"], "lr: got an unknown key"),
    (["sweep", "{sweep:SWEEP_STATIC_IN_GRID}", "--out", "{tmp}/r"], "[grid] hidden: got a static key"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_GRID}", "--out", "{tmp}/r"], "[grid] nosuch: got an unknown key"),
    (["sweep", "{sweep:SWEEP_EMPTY_GRID}", "--out", "{tmp}/r"], "[grid] actor_lr: got []"),
    (["sweep", "{sweep:SWEEP_NUMERIC_STATIC}", "--out", "{tmp}/r"],
     "[static] actor_lr: got a numeric hyperparameter"),
    (["sweep", "{sweep:SWEEP_EMPTY_STATIC}", "--out", "{tmp}/r"], "[static] hidden: got []"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_STATIC}", "--out", "{tmp}/r"], "[static] nosuch: got an unknown key"),
    (["sweep", "{sweep:SWEEP_SEEDS_STATIC}", "--out", "{tmp}/r"], "[static] seeds"),
    (["sweep", "{sweep:SWEEP_REPEATED_STATIC}", "--out", "{tmp}/r"], "allowed distinct choices"),
    (["sweep", "{sweep:SWEEP_BAD_STATIC}", "--out", "{tmp}/r"], "descriptor: got 'nope'"),
    (["sweep", "{sweep:SWEEP_TWO_TABLES}", "--out", "{tmp}/r"], "actor_lr: got it in both [set] and [grid]"),
    (["sweep", "{sweep:SWEEP_UNKNOWN_SET}", "--out", "{tmp}/r"], "[set]: got unknown key 'nosuch'"),
    (["sweep", "{sweep:SWEEP_SEEDS_TWICE}", "--out", "{tmp}/r"],
     "seeds: got it at the top level and in [set]"),
    (["sweep", "{sweep:SWEEP_SEEDS_0}", "--out", "{tmp}/r"], "seeds: got 0, allowed an integer >= 1"),
    (["sweep", "{sweep:SWEEP_SET_LIST}", "--out", "{tmp}/r"],
     "actor_lr: got [0.001, 0.0001], allowed one number ([set])"),
    (["sweep", "{sweep:SWEEP_SET_TWICE}", "--out", "{tmp}/r"], "not valid TOML"),
    (["sweep", "{sweep:SWEEP_BAD_SET}", "--out", "{tmp}/r"], "tau: got 0, allowed > 0"),
    (["sweep", "{sweep:SWEEP_GRID_TEXT}", "--out", "{tmp}/r"],
     "[grid] actor_lr: got ['a'], allowed a non-empty list of numbers"),
    (["sweep", "{tmp}", "--out", "{tmp}/r"], "FILE: got"),
    (["sweep", "/nonexistent.toml", "--out", "{tmp}/r"], "no such file"),
    (["sweep", "{sweep:SWEEP_GRID}"], "--out"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{file}"], "--out: got"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "h:1"], "only some"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "nohost",
      "--num-processes", "2", "--process-id", "0"], "--coordinator: got 'nohost'"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "127.0.0.1:1",
      "--num-processes", "2", "--process-id", "2"], "--process-id: got 2"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "127.0.0.1:70000",
      "--num-processes", "2", "--process-id", "0"], "--coordinator: got '127.0.0.1:70000'"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--coordinator", "127.0.0.1:1",
      "--num-processes", "0", "--process-id", "0"], "--num-processes: got 0, allowed >= 1"),
    (["sweep", "{sweep:SWEEP_GRID}", "--out", "{tmp}/r", "--matmul-precision", "nope"],
     "--matmul-precision"),
    # ---------------------------------------------------------------- evaluate
    (["evaluate", "--run", "/nonexistent"], "no run.json"),
    (["evaluate", "--run", "{file}"], "no run.json"),
    (["evaluate", "--run", "/nonexistent", "--n", "0"], "--n: got 0"),
    (["evaluate", "--run", "/nonexistent", "--lesion-seed", "2"], "--lesion-seed: got lesion seed 2, allowed"),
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
    (["render", "--fps", "0"], "--fps: got 0, allowed >= 1"),
    (["render", "--every", "0"], "--every: got 0, allowed >= 1"),
    # ---------------------------------------------------------------- demo
    (["demo", "--out", "{tmp}/r", "--total-steps", "0"], "--total-steps: got 0, allowed >= 1"),
    (["demo", "--out", "{tmp}/r", "--eval-n", "0"], "eval_n: got 0, allowed >= 1"),
    # ---------------------------------------------------------------- bench
    (["bench", "planner", "--sizes", "1", "0"], "--sizes: got 1 0, allowed integers >= 1"),
    (["bench", "planner", "--ref-lesions", "0"], "--ref-lesions: got 0, allowed >= 1"),
    (["bench", "planner", "--repeats", "0"], "--repeats: got 0, allowed >= 1"),
    (["bench", "env", "--sizes", "0"], "--sizes: got '0', allowed comma-separated positive integers"),
    (["bench", "env", "--sizes", "1,x"], "--sizes: got '1,x', allowed"),
    *[(["bench", "env", flag, "0"], f"{flag}: got 0, allowed >= 1")
      for flag in ("--steps", "--loop-envs", "--numpy-max", "--repeats")],
    (["bench", "learner", "--seeds", "0"], "--seeds: got '0', allowed comma-separated integers >= 1"),
    (["bench", "learner", "--networks", "nope"],
     "--networks: got 'nope', allowed a comma-separated subset of paper,fast,efficient"),
    (["bench", "learner", "--iters", "0"], "--iters: got 0, allowed >= 1"),
    (["bench", "learner", "--time-limit", "0"], "--time-limit: got 0.0, allowed > 0"),
    (["bench", "sweep", "--runs", "0"], "--runs: got '0', allowed comma-separated integers >= 1"),
    (["bench", "sweep", "--devices", "0"], "--devices: got '0', allowed comma-separated integers >= 1"),
    (["bench", "sweep", "--iters", "0"], "--iters: got 0, allowed >= 1"),
    (["bench", "sweep", "--repeats", "0"], "--repeats: got 0, allowed >= 1"),
    (["bench", "sweep", "--cpu-devices", "-1"], "--cpu-devices: got -1, allowed >= 0"),
    (["bench", "sweep", "--run-block", "-1"], "--run-block: got -1, allowed >= 0 (0: auto)"),
    (["bench", "sweep", "--time-limit", "0"], "--time-limit: got 0.0, allowed > 0"),
    (["bench", "sweep", "--preset", "nope"], "--preset: got 'nope'"),
    ([*_SE, "--methods", "efficient,nope"], "--methods: got 'efficient,nope', allowed a comma-separated"),
    *[([*_SE, flag, "0"], f"{flag}: got 0, allowed >= 1")
      for flag in ("--seeds", "--eval-every", "--eval-n", "--budget")],
    ([*_SE, "--lesion-seed", "-1"], "--lesion-seed: got -1, allowed >= 0"),
    ([*_SE, "--budget-of", "fast=0"], "--budget-of: got 'fast=0', allowed METHOD=STEPS"),
    ([*_SE, "--budget-of", "nope=5"], "--budget-of: got 'nope=5', allowed METHOD=STEPS"),
    (["bench", "sample-efficiency", "--out", "{file}/r"], "allowed a directory that can be created"),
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
            a = a.replace("{file}", str(p))
        out.append(a.replace("{tmp}", str(tmp_path)))
    return out


class Accepted(Exception):
    """Raised where an accepted input would start real work (training, writing a GIF)."""


@pytest.fixture(autouse=True)
def _no_real_work(monkeypatch, request):
    if request.node.get_closest_marker("real_driver"):  # the check lives in the driver
        return
    from lapjax.runs import driver, sweep
    from lapjax.env import render
    from lapjax.bench import env as bench_env
    from lapjax.bench import learner as bench_learner
    from lapjax.bench import planner as bench_planner
    from lapjax.bench import sample_efficiency as bench_se
    from lapjax.bench import sweep as bench_sweep

    def refuse(*a, **k):
        raise Accepted("the bad input was accepted")

    monkeypatch.setattr(driver, "run_training", refuse)
    monkeypatch.setattr(sweep, "run_sweep", refuse)
    monkeypatch.setattr(render, "save_episode_gif", refuse)
    monkeypatch.setattr(render, "save_state_figure", refuse)
    # the benchmarks: what each run() calls once its flags are checked
    monkeypatch.setattr(bench_planner, "run_bench", refuse)
    monkeypatch.setattr(bench_env, "measure", refuse)
    monkeypatch.setattr(bench_learner, "_case", refuse)
    monkeypatch.setattr(bench_learner, "_replay_case", refuse)
    monkeypatch.setattr(bench_sweep, "measure", refuse)
    monkeypatch.setattr(bench_sweep, "_child_argv", refuse)  # the forced-CPU-devices rerun
    monkeypatch.setattr(bench_se, "run_lapjax", refuse)
    monkeypatch.setattr(bench_se, "run_peer", refuse)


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
    # "<flag or key>: got <value>, allowed <range>", or argparse's own wording for its checks
    message = lines[0].split(": error: ", 1)[1]
    assert (": got " in message and "allowed" in message) or message.startswith(
        ("argument ", "the following arguments are required")), message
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
    from lapjax.train import presets

    for good in ({"env.lesion_high": 0.07}, {"env.lesion_low": 0.0}, {"env.hold_steps": 50},
                 {"env.max_step": 0.1}, {"seed_offset": 2**32 - 1, "seeds": 1},
                 {"batch_size": 500, "buffer_size": 500}, {"env.init_low": -1.0}):
        presets.apply_overrides(presets.preset("fast"), good)


@pytest.mark.real_driver
def test_train_into_a_directory_that_holds_a_run(tmp_path, capsys):
    """A fresh ``lapjax train`` refuses a directory with checkpoints in it (before training)."""
    out = tmp_path / "run"
    (out / "checkpoints" / "0").mkdir(parents=True)
    code = main(["train", "--preset", "fast", "--total-steps", "1000", "--no-progress",
                 "--out", str(out)])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith("lapjax train: error: --out: got ") and "already holds a run" in lines[0]
    assert not (out / "run.json").exists() and not (out / "metrics.csv").exists()  # nothing written
