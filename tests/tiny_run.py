"""One tiny real-env training setting shared by the learner tests (tests only).

Every test that trains LaparoscopeEnv through ``lapjax.train`` and ``lapjax.runs`` (checkpoints, sweeps,
the env smoke test) uses these same *static* choices, so the whole suite traces
and compiles one chunk program and one evaluation program
(:func:`lapjax.train.program.program_for` caches them per process).  Tests vary only what is
not static: numeric hyperparameters and ``env.*`` weights (array leaves), the budget's
number of chunks, and the run axis (2 runs: 2 seeds, or a 2-point grid x 1 seed).
"""

from lapjax.train import presets

TINY = {"hidden": (16, 16), "action_layer": 0, "batch_norm": False, "init": "lecun",
        "td3": True, "policy_delay": 2, "exploration": "gaussian", "num_envs": 4,
        "batch_size": 16, "buffer_size": 2048, "replay": "ring", "warmup_steps": 32,
        "task_pool": 8, "total_steps": 480, "chunk_steps": 160, "seeds": 2, "eval_n": 16,
        "eval_every": 320, "episode_length": 60,
        "gamma": 0.98}  # fast's until 2026-12-18: the golden files' runs keep it


def tiny_settings(**kw) -> dict:
    return presets.apply_overrides(presets.preset("fast"), {**TINY, **kw})
