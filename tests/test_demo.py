"""`lapjax demo` (the README's main job) end to end on a tiny budget."""

import json

from lapjax.cli import main


def test_demo_prints_plan_and_success_rate_and_writes_plot(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--total-steps", "6000", "--eval-n", "16", "--no-progress"])
    text = capsys.readouterr().out
    assert code == 0
    assert "incision" in text and "beta" in text and "c_p = 0.2270" in text
    assert "success rate" in text
    assert [ln[:3] for ln in text.splitlines() if ln[:3] in ("1/3", "2/3", "3/3")] == [
        "1/3", "2/3", "3/3"]  # says what it is doing, in order
    assert "until 95% of 16 unseen lesions" in text and "used its whole budget" in text
    assert (out / "curves.png").stat().st_size > 5_000
    summary = json.loads((out / "summary.json").read_text())
    assert 0.0 <= summary["mean"]["success_rate"] <= 1.0
    assert summary["mean"]["env_steps"] >= 6000
    record = json.loads((out / "run.json").read_text())
    assert record["settings"]["stop_at_success"] == 0.95  # stops at the target by default


def test_demo_refuses_a_stop_target_outside_0_1(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--stop-at", "1.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--stop-at: got 1.5, allowed 0 .. 1" in err[0]
