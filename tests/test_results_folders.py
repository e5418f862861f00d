"""Committed results folders under docs/results/: every method, scenario, group or run that
a folder's tables name is one that folder's summary names (a benchmark's or study's
results.json, a sweep's sweep.json and results.csv), so the notebooks and tables that
join them by name find every row."""

import csv
import gzip
import json
from pathlib import Path

import pytest

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results"
SUMMARIES = ("results.json", "sweep.json")


def _is_summary_folder(folder: Path) -> bool:
    return any((folder / s).is_file() for s in SUMMARIES)


def _folders() -> list[Path]:
    """Every folder under docs/results/ (at any depth) with a results.json or sweep.json."""
    return sorted({p.parent for s in SUMMARIES for p in RESULTS.rglob(s)})


def _tables(folder: Path) -> list[Path]:
    """The CSV tables (.csv, .csv.gz) of ``folder`` and its subfolders, except those of a
    subfolder that has a summary of its own."""
    out = []
    for p in sorted(folder.rglob("*")):
        if not p.name.endswith((".csv", ".csv.gz")):
            continue
        owner = p.parent
        while owner != folder and not _is_summary_folder(owner):
            owner = owner.parent
        if owner == folder:
            out.append(p)
    return out


def _rows(path: Path) -> list[dict]:
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rt", newline="") as fh:
        return list(csv.DictReader(fh))


def _run_id(v: str):
    """A sweep's run index as its readers take it (a number: "3" and "3.0" are run 3)."""
    try:
        return float(v)
    except ValueError:
        return v


def _check_results_json(folder: Path) -> list[str]:
    rep = json.loads((folder / "results.json").read_text())
    names = {}
    if "methods" in rep:
        names["method"] = {m["method"] for m in rep["methods"]}
    if "scenarios" in rep:
        names["scenario"] = set(rep["scenarios"])
    assert names, f"{folder}: results.json names neither methods nor scenarios"
    checked = []
    for table in _tables(folder):
        rows = _rows(table)
        for column, known in names.items():
            if rows and column in rows[0]:
                unknown = sorted({r[column] for r in rows} - known)
                assert not unknown, (f"{table.relative_to(RESULTS)}: {column}s {unknown} are not "
                                     f"in results.json ({sorted(known)})")
                checked.append(table.name)
                if table.name == "curves.csv":  # every method has its evaluation curve
                    missing = sorted(known - {r[column] for r in rows})
                    assert not missing, f"{table.relative_to(RESULTS)}: no rows for {missing}"
    if "method" in names:  # the per-method METHOD.json files a benchmark writes
        for f in sorted(folder.glob("*.json")):
            d = json.loads(f.read_text())
            if f.name != "results.json" and isinstance(d, dict) and "method" in d:
                assert d["method"] in names["method"], f"{f.relative_to(RESULTS)}: {d['method']!r}"
                checked.append(f.name)
    return checked


def _assert_runs_known(table: Path, named: set, runs: set) -> None:
    extra = sorted(named - runs, key=str)
    assert not extra, f"{table.relative_to(RESULTS)}: (group, run) {extra} not in results.csv"


def _check_sweep(folder: Path) -> list[str]:
    groups = {g["name"] for g in json.loads((folder / "sweep.json").read_text())["groups"]}
    results = _rows(folder / "results.csv")
    runs = {(r["group"], _run_id(r["run"])) for r in results}
    checked = []
    for table in _tables(folder):
        rows = _rows(table)
        if not rows:
            continue
        name = table.name.removesuffix(".gz").removesuffix(".csv")
        if "group" in rows[0]:
            unknown = sorted({r["group"] for r in rows} - groups)
            assert not unknown, f"{table.relative_to(RESULTS)}: groups {unknown} not in sweep.json"
            checked.append(table.name)
            if "run" in rows[0] and table.name != "results.csv":
                _assert_runs_known(table, {(r["group"], _run_id(r["run"])) for r in rows}, runs)
        elif "run" in rows[0] and name.endswith("_eval") and name.split("_")[0] in groups:
            group = name.split("_")[0]  # gNNN_eval.csv: that group's evaluation curves
            _assert_runs_known(table, {(group, _run_id(r["run"])) for r in rows}, runs)
            checked.append(table.name)
    return checked


@pytest.mark.parametrize("folder", [pytest.param(f, id=str(f.relative_to(RESULTS)))
                                    for f in _folders()])
def test_tables_name_only_what_the_folders_summary_names(folder):
    checked = []
    if (folder / "results.json").is_file():
        checked += _check_results_json(folder)
    if (folder / "sweep.json").is_file():
        checked += _check_sweep(folder)
    assert checked, f"{folder}: no table of this folder was checked"


def test_the_folders_with_episodes_and_curves_are_found():
    """The discovery is not empty: the two benchmark folders with training episodes
    (episodes.csv, episodes.csv.gz) and curves.csv are among the folders checked."""
    found = {f.relative_to(RESULTS).as_posix(): f for f in _folders()}
    for name, episodes in (("sample_efficiency", "episodes.csv"), ("heldout", "episodes.csv.gz")):
        assert name in found
        assert episodes in {t.name for t in _tables(found[name])}
        assert "curves.csv" in {t.name for t in _tables(found[name])}
