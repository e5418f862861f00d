"""lapjax.report.plotting.episode_bins against a direct per-bin computation."""

import random

import numpy as np
import pytest

from lapjax.report.plotting import episode_bins


def test_bins_are_means_of_consecutive_episodes_per_run():
    rng = random.Random(0)
    rows, want = [], {}
    for group, n in (("g000", 7), ("g001", 10)):
        for run in (0, 1):
            eps = [{"group": group, "run": run, "episode": e + 1, "env_steps": 64 * (e + 1),
                    "total_reward": rng.uniform(-5, 5), "steps_to_target": rng.randint(1, 600),
                    "success": rng.randint(0, 1)} for e in range(n)]
            for i in range(0, n, 3):  # width 3 by hand
                b = eps[i:i + 3]
                want[(group, run, i + 1)] = (b[-1]["episode"], len(b), b[-1]["env_steps"],
                                             sum(r["total_reward"] for r in b) / len(b),
                                             sum(r["success"] for r in b) / len(b))
            rows += eps
    rng.shuffle(rows)  # file order must not matter
    got = episode_bins(rows, 3)
    assert len(got) == len(want) == 2 * (3 + 4)
    for g in got:
        last, count, steps, reward, succ = want[(g["group"], g["run"], g["first_episode"])]
        assert (g["last_episode"], g["episodes"], g["env_steps"]) == (last, count, steps)
        assert g["total_reward"] == pytest.approx(reward) and g["success"] == pytest.approx(succ)
    # the leftover bin of a 7-episode run holds its 7th episode alone
    tail = [g for g in got if g["group"] == "g000" and g["run"] == 0][-1]
    assert (tail["first_episode"], tail["episodes"]) == (7, 1)
    assert np.isclose(sum(g["episodes"] for g in got), 2 * 7 + 2 * 10)
    with pytest.raises(ValueError, match="width"):
        episode_bins(rows, 0)
