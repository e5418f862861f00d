"""``benchmarks/heldout_table.py``: result directories side by side, success at
checkpoints (nearest evaluation within 5 %), and the probability of improvement between
methods against a direct count over seed pairs."""

import csv
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def _mod(name: str = "heldout_table"):
    """A script of ``benchmarks/`` imported as a module."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write(d: Path, method: str, curves: dict, own_protocol: dict | None = None) -> None:
    """A minimal result directory as lapjax bench sample-efficiency writes it (a row
    with its own protocol, as --seeds-of and the like write, where given)."""
    d.mkdir()
    reach = {"per_seed": [None] * len(curves), "reached": 0, "seeds": len(curves),
             "median": None, "median_ci": [None, None]}
    row = {"method": method, "seeds": len(curves), "compile_s": 1.0,
           "env_steps_to_90": reach, "env_steps_to_95": reach,
           "updates_to_90": {"median": 5.0}, "wall_s_to_90": {"median": 2.0},
           "updates_to_95": {"median": None}, "wall_s_to_95": {"median": None},
           "final_median_ratio_to_min": {"median": 1.0}}
    if own_protocol:
        row["protocol"] = own_protocol
    (d / "results.json").write_text(json.dumps({"protocol": {"seed_offset": 100},
                                                "methods": [row]}))
    with open(d / "curves.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "seed", "env_steps", "success_rate"])
        for seed, pts in curves.items():
            for x, y in pts:
                w.writerow([method, seed, x, y])


def test_checkpoints_and_probability_of_improvement(tmp_path):
    ht = _mod()
    a = {100: [(10_000, 0.5), (20_000, 0.9)], 101: [(10_000, 0.6), (20_000, 0.8)],
         102: [(10_000, 0.7), (20_000, 0.95)]}
    # brax-like evaluation points: 20,704 is within 5 % of 20k, 11,376 is not of 10k
    b = {100: [(11_376, 0.1), (20_704, 0.8)], 101: [(11_376, 0.2), (20_704, 0.7)]}
    _write(tmp_path / "a", "A", a)
    _write(tmp_path / "b", "B", b, own_protocol={"seed_offset": 7})
    rows, curves = ht.load([tmp_path / "a", tmp_path / "b"])
    assert [r["method"] for r in rows] == ["A", "B"]
    assert ht.per_seed_at(curves["B"], 20_000) == [0.8, 0.7]
    assert ht.per_seed_at(curves["B"], 10_000) is None
    assert ht.success_at(curves["A"], 20_000) == 0.9  # median of 0.9, 0.8, 0.95
    assert ht.success_at(curves["B"], 20_000) == pytest.approx(0.75)
    imp = ht.improvements(curves, at=(10_000, 20_000), every_pair=True)
    assert [(r["env_steps"], r["a"], r["b"]) for r in imp] == [(20_000, "A", "B")]
    # direct count over the 3 x 2 pairs: A's 0.9, 0.8, 0.95 against B's 0.8, 0.7
    # 0.9 > both (2), 0.8 ties 0.8 and beats 0.7 (1.5), 0.95 > both (2): 5.5 / 6
    assert imp[0]["p"] == pytest.approx(5.5 / 6)
    lo, hi = imp[0]["ci"]
    assert lo <= imp[0]["p"] <= hi and imp[0]["separation"] is None
    assert imp[0]["separated"] == (not lo <= 0.5 <= hi and imp[0]["rank_p"] < 0.05)
    text = ht.table(rows, curves)
    assert "| `A` | 3 (from 100) |" in text and "90.0 %" in text and "75.0 %" in text
    assert "| `B` | 2 (from 7) |" in text, "a row's own protocol before the directory's"
    assert "(3 seeds together)" in text and "(2 seeds together)" in text  # not peers
    assert "| 5 / n.r. | 2 / n.r. (3 seeds together) |" in text, "to 90 % / to 95 %"
    lines = text.splitlines()
    assert lines[-1].startswith("| paper, descriptor two") and "240k env steps" in lines[-1]
    assert {line.count("|") for line in lines} == {lines[0].count("|")}, "every row's cells"
    assert ht._timed({"method": "ppo-256", "seeds": 10}) == "per seed"
    assert "5.5" not in ht.improvement_table(imp) and "0.92" in ht.improvement_table(imp)


def _curves(seeds_success: list[float]) -> dict:
    return {100 + i: [(30_000, y)] for i, y in enumerate(seeds_success)}


def test_the_pairs_a_reader_needs_and_complete_separation(tmp_path):
    """Each method against the best method of another library and against the paper's
    learner, each pair once; a pair whose every seed of one side beats the other's is
    printed as the count with the exact rank-test p, never as a [1.00, 1.00] interval,
    and a pair with one seed on a side is never "separated"."""
    ht = _mod()
    curves = {"efficient": _curves([0.97, 0.96, 0.98, 0.99, 0.95]),
              "efficient-no-her": _curves([0.5, 0.6, 0.7, 0.4, 0.55]),
              "sac-utd-1": _curves([0.80, 0.85, 0.82, 0.90, 0.81]),  # brax
              "ppo-256": _curves([0.1, 0.2, 0.15, 0.3, 0.12]),  # brax
              "sb3-td3-her": _curves([0.3]),  # one seed
              "paper-d2": _curves([0.0, 0.01, 0.0, 0.02, 0.0])}
    assert [ht.family(m) for m in curves] == ["lapjax", "lapjax", "brax", "brax", "sb3",
                                              "lapjax"]
    pairs = ht.needed_pairs(curves, 30_000)
    assert pairs == [("efficient", "sac-utd-1"), ("efficient", "paper-d2"),
                     ("efficient-no-her", "sac-utd-1"), ("efficient-no-her", "paper-d2"),
                     ("sac-utd-1", "paper-d2"), ("ppo-256", "efficient"),
                     ("ppo-256", "paper-d2"), ("sb3-td3-her", "efficient"),
                     ("sb3-td3-her", "paper-d2")]
    imp = {(r["a"], r["b"]): r for r in ht.improvements(curves, at=(30_000,))}
    assert set(imp) == set(pairs)
    sep = imp[("efficient", "sac-utd-1")]
    assert sep["separation"] == "5 of 5 above all 5" and sep["separated"]
    assert sep["rank_p"] == pytest.approx(2 / 252)
    one = imp[("sb3-td3-her", "efficient")]
    assert one["separation"] == "5 of 5 above all 1" and not one["separated"]
    text = ht.improvement_table(list(imp.values()))
    assert "[1.00, 1.00]" not in text and "[0.00, 0.00]" not in text
    assert "1.00: 5 of 5 above all 5 (`efficient`) | 0.0079 | yes |" in text
    assert "0.00: 5 of 5 above all 1 (`efficient`) | – | no |" in text
    every = ht.improvements(curves, at=(30_000,), every_pair=True)
    assert len(every) == 15


def test_merge_renames_replaces_and_orders(tmp_path):
    """``benchmarks/heldout_merge.py``: DEST's renamed method keeps its rows under the new
    name, SRC's method of a shared name replaces DEST's, every file in the given order,
    the episodes gzipped as DEST had them; another protocol is refused."""
    import gzip

    ht, hm = _mod(), _mod("heldout_merge")
    dest, src = tmp_path / "dest", tmp_path / "src"
    _write(dest, "old", {100: [(10_000, 0.5)], 101: [(10_000, 0.6)]})
    _write(src, "new", {100: [(5_000, 0.7)], 101: [(5_000, 0.9)]})
    rd = json.loads((dest / "results.json").read_text())  # a second DEST method, replaced
    rd["methods"].append({**rd["methods"][0], "method": "new", "seeds": 7})
    (dest / "results.json").write_text(json.dumps(rd))
    with open(dest / "curves.csv", "a", newline="") as fh:
        csv.writer(fh).writerow(["new", 100, 10_000, 0.1])
    with gzip.open(dest / "episodes.csv.gz", "wt") as fh:
        fh.write("method,seed,episode\nold,100,1\nnew,100,1\n")
    (src / "episodes.csv").write_text("method,seed,episode\nnew,100,1\nnew,100,2\n")
    names = hm.merge(dest, src, {"old": "renamed"}, {}, ["renamed", "new"])
    assert names == ["renamed", "new"]
    rows, curves = ht.load([dest])
    assert [r["method"] for r in rows] == ["renamed", "new"] and rows[1]["seeds"] == 2
    assert ht.per_seed_at(curves["renamed"], 10_000) == [0.5, 0.6]
    assert ht.per_seed_at(curves["new"], 5_000) == [0.7, 0.9]
    assert ht.per_seed_at(curves["new"], 10_000) is None, "DEST's rows of 'new' replaced"
    with gzip.open(dest / "episodes.csv.gz", "rt") as fh:
        assert fh.read().splitlines() == ["method,seed,episode", "renamed,100,1",
                                          "new,100,1", "new,100,2"]
    other = tmp_path / "other"
    _write(other, "x", {100: [(10_000, 0.5)]})
    rx = json.loads((other / "results.json").read_text())
    rx["protocol"]["seed_offset"] = 0
    (other / "results.json").write_text(json.dumps(rx))
    with pytest.raises(SystemExit, match="protocol seed_offset"):
        hm.merge(dest, other, {}, {}, None)


def test_a_test_split_row_absent_from_the_ledger_is_refused(tmp_path):
    """A results folder of the test split prints only rows the ledger holds (same method
    and settings hash), each with how often its settings met the test split."""
    from lapjax.bench import splits

    ht = _mod()
    d = tmp_path / "t"
    _write(d, "efficient", {1000: [(30_000, 0.96)], 1001: [(30_000, 0.97)]})
    rep = json.loads((d / "results.json").read_text())
    rep["protocol"] = {"split": "test", "seed_offset": 1000, "lesion_seed": 2}
    rep["methods"][0]["settings_hash"] = "abc123abc123"
    (d / "results.json").write_text(json.dumps(rep))
    ledger = tmp_path / "ledger.csv"
    with pytest.raises(SystemExit, match="not a finished run of the ledger"):
        ht.load([d], ledger)  # no ledger at all
    kw = dict(budget=30_000, eval_every=5_000, smoke=False, eval_n=1000)
    row = splits.ledger_row("finished", "efficient", {"x": 1}, **kw)
    splits.append(ledger, row)  # another setting's line
    with pytest.raises(SystemExit, match="'efficient' \\(settings hash abc123abc123\\)"):
        ht.load([d], ledger)
    mine = {**row, "settings_hash": "abc123abc123"}
    splits.append(ledger, {**mine, "status": "started"})
    with pytest.raises(SystemExit, match="not a finished run"):
        ht.load([d], ledger)  # started, never finished
    splits.append(ledger, mine)
    rows, curves = ht.load([d], ledger)
    assert rows[0]["test_runs"] == 1
    assert "| `efficient` | 2 (from 1000; test runs: 1) |" in ht.table(rows, curves)
    splits.append(ledger, {**mine, "status": "started", "smoke": 1})
    assert ht.load([d], ledger)[0][0]["test_runs"] == 1, "a smoke run is no test run"
    splits.append(ledger, {**mine, "status": "started"})  # an interrupted second look
    assert ht.load([d], ledger)[0][0]["test_runs"] == 2
    # other settings under the same name met the test split too: the table says so
    splits.append(ledger, {**row, "status": "started"})
    rows, curves = ht.load([d], ledger)
    assert "(from 1000; test runs: 2, 3 under this name) |" in ht.table(rows, curves)
