"""Resume == uninterrupted (byte-identical CSVs) for the learner's state-carrying families
beyond tests/test_checkpoint.py's ring-replay TD3: hindsight relabelling with n-step
returns, OU exploration and lr / noise decays; the paper's DDPG with batch norm and
epsilon-greedy exploration.  Its own file, so the suite's second worker can take it."""

import json

import pytest

import golden
from lapjax.runs import checkpoint, driver
from test_checkpoint import _assert_same_bytes, _kill_after_first_chunk_and_resume, _settings, _strip

# The learner's other state-carrying families, each at TINY's budget (3 chunks of 160 env
# steps, 2 seeds) and one compiled program of its own.  Episodes of 30 steps end and
# restart inside the first chunk (40 iterations), so the state a resume must restore is
# past its start: the episode counter (the eps schedule), the per-env episode ids and a
# partly filled, later wrapping HER ring (61 slots per env, 120 iterations), BN running
# statistics, the OU noise of episodes in progress; lr and noise decays are at their
# chunk-2 position (program._progress of the start iteration over the whole budget).
RESUME_FAMILIES = {
    # hindsight relabelling with 3-step returns (presets.EFFICIENT; her needs buffer_size
    # >= (2 * episode_length + 1) * num_envs), with OU exploration, cosine lr decay and
    # linear noise decay over the run (one program for both, to keep the suite short)
    "her-nstep-ou-decays": {"replay": "her", "n_step": 3, "her_ratio": 0.8, "layer_norm": True,
                            "eval_actor": "target", "buffer_size": (2 * 30 + 1) * 4,
                            "exploration": "ou", "ou_theta": 0.3, "lr_final": 0.1,
                            "noise_final": 0.25},
    # the paper's DDPG (presets.PAPER): BN, eps-greedy, one critic, L1/L2 critic penalty
    "paper-ddpg": {"batch_norm": True, "exploration": "eps", "eps_start": 1.0, "eps_end": 0.1,
                   "eps_decay_episodes": 10.0, "td3": False, "policy_delay": 1,
                   "critic_l1": 0.1, "critic_l2": 1e-3, "init": "paper", "action_layer": 1},
}


@pytest.mark.parametrize("family", sorted(RESUME_FAMILIES))
def test_resume_equals_uninterrupted_per_family(family, tmp_path):
    import csv

    from lapjax.train.program import updates_at

    feature = RESUME_FAMILIES[family]
    s = _settings(episode_length=30, **feature)
    full = tmp_path / "full"
    summary = driver.run_training(s, {}, full, progress=False, plot=False)
    out = tmp_path / "killed"
    resumed = _kill_after_first_chunk_and_resume(s, out)
    _assert_same_bytes(out, full)
    assert _strip(resumed) == _strip(summary)
    assert checkpoint.latest_step(out) == 2
    # not vacuous: the feature is on in the saved settings, all 3 chunks ran, episodes
    # ended in every chunk (one chunk is 40 iterations, an episode at most 30) and both
    # evaluations (320 env steps, final 480) were written
    saved = json.loads((out / "run.json").read_text())["settings"]
    assert {k: saved[k] for k in feature} == feature
    assert [(r["env_steps"], r["updates"]) for r in summary["runs"]] == [
        (480, updates_at(s, 480))] * 2
    with open(full / "metrics.csv") as fh:
        ends = [int(r["env_steps"]) for r in csv.DictReader(fh)]
    assert {(e - 1) // 160 for e in ends} == {0, 1, 2}
    with open(full / "eval.csv") as fh:
        assert [int(r["env_steps"]) for r in csv.DictReader(fh)] == [320, 320, 480, 480]
    golden.check(family, full)  # tests/golden.py: the committed bytes (last: it may skip)


