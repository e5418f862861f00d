"""``benchmarks/reward_efficient_table.py``: the reward study's cells from sweep results and
the validation rows, success at the checkpoints, censored env steps to 95 %, every pair."""

import csv
import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _mod():
    spec = importlib.util.spec_from_file_location(
        "reward_efficient_table", ROOT / "benchmarks" / "reward_efficient_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cells_checkpoints_censoring_and_pairs(tmp_path):
    rt = _mod()
    sweep = tmp_path / "her"
    sweep.mkdir()
    xs = [9984, 19968, 29952, 49920, 50000]
    with open(sweep / "results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["group", "run", "seed", "her_ratio", "reward", "env_steps", "success_rate",
                    "median_ratio_to_min"])
        for s in range(100, 103):  # tutorial reaches 95 % at 29,952 (seed 102: never)
            ys = [0.5, 0.9, 0.96, 0.97, 0.97] if s < 102 else [0.4, 0.8, 0.9, 0.94, 0.94]
            for x, y in zip(xs, ys):
                w.writerow(["g000", s - 100, s, 0.8, "tutorial", x, y, 1.0 + (s - 100) / 10])
    held = tmp_path / "heldout"
    held.mkdir()
    with open(held / "curves.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "seed", "env_steps", "success_rate", "median_ratio_to_min"])
        for s in (100, 101, 102, 109):  # seed 109 is not one of the study's seeds
            for x, y in zip([4992, 9984, 19968, 29952, 49920], [0.1, 0.7, 0.95, 0.99, 0.99]):
                w.writerow(["efficient", s, x, y, 1.0])
            w.writerow(["fast", s, 50_000, 0.1, 2.0])
    cells = {**rt.load_sweep(sweep), **rt.load_heldout(held)}
    assert set(cells) == {("tutorial", 0.8, None), ("log", 0.8, None)}
    assert sorted(cells[("log", 0.8, None)]) == [100, 101, 102]
    table = rt.summary(cells)
    tut = table[("tutorial", 0.8, None)]
    assert tut["success_10000"]["per_seed"] == [0.5, 0.5, 0.4]
    assert tut["success_50000"]["median"] == pytest.approx(0.97)  # 50,000 nearest
    assert tut["to_95"]["per_seed"] == [29952, 29952, math.inf]
    assert tut["to_95"]["reached"] == 2 and tut["to_95"]["median"] == 29952
    assert tut["ratio"] == pytest.approx(1.1)
    assert table[("log", 0.8, None)]["to_95"]["median"] == 19968
    (pair,) = rt.pairs(table)
    assert pair["a"] == ("log", 0.8, None) and pair["p"] == 1.0  # 0.99 above 0.97, 0.97, 0.94
    assert pair["separation"] == "3 of 3 above all 3" and not pair["separated"]  # p = 0.1
    text = rt.markdown(table, [pair])
    assert text.splitlines()[2].startswith("| `log` | HER 0.8 | 3 |")
    assert "| 30k [30k, n.r.] (2/3) |" in text


def test_potential_cells_are_kept_apart_by_their_shaping_discount(tmp_path):
    """Two sweeps of `potential` at shaping discounts 0.9 and 0.95 are two cells (and two
    rows), where a reward without a shaping discount ignores the column."""
    rt = _mod()
    for name, g in (("a", 0.9), ("b", 0.95)):
        d = tmp_path / name
        d.mkdir()
        with open(d / "results.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["group", "run", "seed", "her_ratio", "reward", "env.shaping_gamma",
                        "env_steps", "success_rate", "median_ratio_to_min"])
            for s in (100, 101):
                w.writerow(["g000", s - 100, s, 0.0, "potential", g, 49920, g - 0.9, 1.0])
                w.writerow(["g001", s - 100, s, 0.0, "paper", g, 49920, 0.5, 1.0])
    cells = {}
    for name in ("a", "b"):
        for k, v in rt.load_sweep(tmp_path / name).items():
            cells.setdefault(k, {}).update(v)
    assert set(cells) == {("potential", 0.0, 0.9), ("potential", 0.0, 0.95), ("paper", 0.0, None)}
    table = rt.summary(cells)
    assert table[("potential", 0.0, 0.95)]["final"] == pytest.approx([0.05, 0.05])
    text = rt.markdown(table, rt.pairs(table))
    assert "| `potential` γΦ 0.95 | none | 2 |" in text and "| `paper` | none | 2 |" in text
