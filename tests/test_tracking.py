"""Experiment tracking (``--log``, :mod:`lapjax.runs.tracking`): TensorBoard event files and
W&B offline runs of a tiny training, read back, before and after a resume (no step
logged twice, none lost); a tiny sweep through the CLI; a missing package is one line,
exit code 2.

Training uses the suite's shared tiny setting (:mod:`tiny_run`: 4 envs, 40 iterations a
chunk, 3 chunks, evaluations at env steps 320 and 480), so no new program is compiled.
W&B runs offline (``WANDB_MODE=offline``) into the test's directory; its ``.wandb`` files
are read with W&B's own protobufs.
"""

from __future__ import annotations

import csv
import glob
import json
import math
import struct
from pathlib import Path

import pytest

pytest.importorskip("tensorboardX")
pytest.importorskip("wandb")

from lapjax.runs import tracking  # noqa: E402
from tiny_run import TINY, tiny_settings  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BOTH = ["tensorboard", "wandb"]
N_ENV, CHUNK_ITERS, ITERS = TINY["num_envs"], TINY["chunk_steps"] // TINY["num_envs"], 120


@pytest.fixture(scope="module")
def wandb_env(tmp_path_factory):
    root = tmp_path_factory.mktemp("wandb")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("WANDB_MODE", "offline")
        mp.setenv("WANDB_DIR", str(root))
        mp.setenv("WANDB_SILENT", "true")
        mp.setenv("WANDB_PROJECT", "lapjax-tests")
        yield root


@pytest.fixture(scope="module")
def trained(tmp_path_factory, wandb_env):
    """(run dir, TensorBoard scalars after the first session, after the resume)."""
    from lapjax.runs import driver

    out = tmp_path_factory.mktemp("track") / "run"
    s = tiny_settings()
    assert driver.run_training(s, None, out, progress=False, plot=False, max_chunks=1,
                               tracker=tracking.make(BOTH, out)) == {}
    first = tracking.read_scalars(out / "tb")
    summary = driver.run_training(s, None, out, resume=True, progress=False, plot=False,
                                  tracker=tracking.make(BOTH, out))
    assert summary["n_runs"] == 2
    return out, first, tracking.read_scalars(out / "tb")


def _csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _window_step(env_steps: int) -> int:
    """The env step of the tracking window an episode ending at ``env_steps`` falls in
    (40 iterations a chunk: 20 windows of 2 iterations)."""
    it = env_steps // N_ENV
    c = (it - 1) // CHUNK_ITERS
    k = it - c * CHUNK_ITERS
    return (c * CHUNK_ITERS + 2 * math.ceil(k / 2)) * N_ENV


def _expected_train(out: Path, run: int) -> dict[int, tuple[float, float, float]]:
    acc: dict[int, list] = {}
    for row in _csv(out / "metrics.csv"):
        if int(row["run"]) == run:
            a = acc.setdefault(_window_step(int(row["env_steps"])), [])
            a.append((float(row["total_reward"]), float(row["success"]),
                      float(row["steps_to_target"])))
    return {k: tuple(sum(x) / len(v) for x in zip(*v)) for k, v in sorted(acc.items())}


# learning iterations: (i + 1) * 4 >= warmup 32; windows end every 2 iterations
LOSS_STEPS = [w * N_ENV for w in range(8, ITERS + 1, 2)]
RUNS = ["run000_seed0", "run001_seed1"]


def test_event_files_hold_every_series_of_every_run(trained):
    out, _, tb = trained
    assert sorted(tb) == RUNS
    evals = _csv(out / "eval.csv")
    for r, name in enumerate(RUNS):
        tags = tb[name]
        assert set(tags) == set(tracking.TAGS), set(tracking.TAGS) ^ set(tags)
        for tag in tracking.LOSS_TAGS:
            assert [s for s, _ in tags[tag]] == LOSS_STEPS, tag
        ev = [e for e in evals if int(e["run"]) == r]
        for col, tag in tracking.EVAL_TAGS.items():
            assert [s for s, _ in tags[tag]] == [int(e["env_steps"]) for e in ev] == [320, 480]
            for (_, v), e in zip(tags[tag], ev):
                want = float(e[col])
                assert (math.isnan(v) and math.isnan(want)) or v == pytest.approx(want, rel=1e-6)
        want = _expected_train(out, r)
        assert want, "the tiny run ends episodes"
        for i, tag in enumerate(tracking.TRAIN_TAGS):
            assert [s for s, _ in tags[tag]] == list(want), tag
            assert [v for _, v in tags[tag]] == pytest.approx([w[i] for w in want.values()],
                                                              rel=1e-6)


def test_a_resume_appends_without_duplicating_steps(trained):
    out, first, tb = trained
    for name in RUNS:
        for tag, pts in tb[name].items():
            steps = [s for s, _ in pts]
            assert steps == sorted(set(steps)), tag  # strictly increasing: none twice
        # the first session stopped after chunk 1 (env step 160) and logged only up to it
        assert max(s for pts in first[name].values() for s, _ in pts) <= CHUNK_ITERS * N_ENV
        assert first[name]["loss/critic"] == [p for p in tb[name]["loss/critic"]
                                              if p[0] <= CHUNK_ITERS * N_ENV]
    # both sessions wrote into the same run directories
    assert len(glob.glob(str(out / "tb" / RUNS[0] / "events.out.tfevents.*"))) == 2


def test_hparams_are_the_settings(trained):
    out, _, _ = trained
    hp = tracking.read_hparams(out / "tb")
    assert sorted(hp) == RUNS
    assert hp[RUNS[1]]["seed"] == 1.0 and hp[RUNS[0]]["hidden"] == "16x16"
    assert hp[RUNS[0]]["num_envs"] == 4.0 and hp[RUNS[0]]["descriptor"] == "fine"


def test_the_purge_rule_drops_what_a_killed_process_wrote_past_its_checkpoint(tmp_path):
    from tensorboardX import SummaryWriter

    with SummaryWriter(str(tmp_path), filename_suffix=".1") as w:  # logged past its checkpoint
        for step in (8, 16, 24):
            w.add_scalar("x", step, step)
    with SummaryWriter(str(tmp_path), purge_step=17, filename_suffix=".2") as w:  # resumed at 16
        w.add_scalar("x", -24.0, 24)
    assert tracking.read_scalars(tmp_path) == {".": {"x": [(8, 8.0), (16, 16.0), (24, -24.0)]}}


# ---------------------------------------------------------------------------- W&B

def _wandb_records(path: str):
    """The records of a ``.wandb`` file: W&B's LevelDB-style log (7-byte file header
    ``:W&B``, 32 KiB blocks of ``crc32, length, type`` chunks) of ``Record`` protobufs."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = Path(path).read_bytes()
    assert data[:4] == b":W&B"
    pos, block, buf = 7, 32768, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:
            pos += left
            continue
        _, n, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0:
            pos += left
            continue
        chunk, pos = data[pos + 7:pos + 7 + n], pos + 7 + n
        if kind in (1, 2):  # full, first
            buf = chunk
        else:  # middle, last
            buf += chunk
        if kind in (1, 4):
            rec = pb.Record()
            rec.ParseFromString(buf)
            yield rec


def _wandb_runs(root: Path) -> dict[str, dict]:
    """``{run id: {"run": the run record (last session's), "history": {key: [steps]},
    "sessions": n}}`` of every offline run under ``root``."""
    runs: dict[str, dict] = {}
    for f in sorted(glob.glob(str(root / "wandb" / "offline-run-*" / "run-*.wandb"))):
        for rec in _wandb_records(f):
            kind = rec.WhichOneof("record_type")
            if kind == "run":
                r = runs.setdefault(rec.run.run_id, {"history": {}, "sessions": 0})
                r["run"] = rec.run
                r["sessions"] += 1
                current = r
            elif kind == "history":
                step = rec.history.step.num
                for item in rec.history.item:
                    key = item.key or "/".join(item.nested_key)
                    if not key.startswith("_"):
                        current["history"].setdefault(key, []).append(step)
    return runs


def test_wandb_offline_runs_hold_the_same_series(trained, wandb_env):
    out, _, tb = trained
    ids = json.loads((out / tracking.RECORD_FILE).read_text())["wandb"]["ids"]
    runs = _wandb_runs(wandb_env)
    mine = {k: v for k, v in runs.items() if k in ids}
    assert sorted(mine) == sorted(ids)
    for r, rid in enumerate(ids):
        w = mine[rid]
        assert w["sessions"] == 2  # the resume continued the same W&B run
        assert w["run"].run_group == "run" and w["run"].job_type == "seeds"
        assert w["run"].display_name == f"run/{RUNS[r]}"
        config = {u.key: json.loads(u.value_json) for u in w["run"].config.update}
        assert config["seed"] == r and config["hidden"] == "16x16"
        assert set(w["history"]) == set(tracking.TAGS)
        for tag, steps in w["history"].items():
            # the two sessions' files are read in their directories' name order, which W&B
            # does not promise is their time order (a CI run once read the resume first)
            assert sorted(steps) == [s for s, _ in tb[RUNS[r]][tag]], tag  # none twice, none lost


# ---------------------------------------------------------------------------- CLI

def test_a_sweep_tracks_every_run_of_every_group(tmp_path, wandb_env, capsys):
    from lapjax.cli import main

    fixed = {k: v for k, v in TINY.items() if k not in ("seeds", "total_steps")}
    lines = ['preset = "fast"', "seeds = 1", "[set]"]
    for k, v in fixed.items():
        val = ("true" if v else "false") if isinstance(v, bool) else (
            f'"{v}"' if isinstance(v, str) else list(v) if isinstance(v, tuple) else v)
        lines.append(f'"{k}" = {val}')
    lines += ["total_steps = 160", "[grid]", "actor_lr = [1e-4, 1e-3]"]
    f = tmp_path / "s.toml"
    f.write_text("\n".join(lines) + "\n")
    out = tmp_path / "sw"
    assert main(["sweep", str(f), "--out", str(out), "--no-progress", "--log", "tensorboard",
                 "--log", "wandb"]) == 0
    tb = tracking.read_scalars(out / "tb")
    names = ["g000/run000_actor_lr=0.0001_seed0", "g000/run001_actor_lr=0.001_seed0"]
    assert sorted(tb) == names
    for n in names:
        assert [s for s, _ in tb[n]["eval/success_rate"]] == [160]
    ids = json.loads((out / "groups" / "g000" / tracking.RECORD_FILE).read_text())["wandb"]["ids"]
    runs = _wandb_runs(wandb_env)
    assert [runs[i]["run"].run_group for i in ids] == ["sw/g000", "sw/g000"]
    assert [runs[i]["run"].job_type for i in ids] == ["actor_lr=0.0001", "actor_lr=0.001"]


@pytest.mark.parametrize("kind,package", [("tensorboard", "tensorboardX"), ("wandb", "wandb")])
def test_a_missing_package_is_one_line_and_exit_2(kind, package, tmp_path, monkeypatch, capsys):
    import sys

    from lapjax.cli import main

    monkeypatch.setitem(sys.modules, package, None)  # import raises ImportError
    for argv in (["train", "--preset", "fast", "--out", str(tmp_path / "t"), "--log", kind],
                 ["sweep", str(ROOT / "sweeps" / "lr_grid.toml"), "--out", str(tmp_path / "s"),
                  "--log", kind]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"lapjax {argv[0]}: error: --log {kind}: needs {package}: "
                       "pip install 'lapjax[track]'"]
    assert not (tmp_path / "t").exists() and not (tmp_path / "s").exists()


def test_wandb_logs_offline_when_no_api_key_is_configured(tmp_path, monkeypatch):
    for k in ("WANDB_MODE", "WANDB_API_KEY", "WANDB_IDENTITY_TOKEN_FILE", "WANDB_BASE_URL"):
        monkeypatch.delenv(k, raising=False)
    netrc = tmp_path / "netrc"
    netrc.write_text("machine example.org login u password p\n")
    monkeypatch.setenv("NETRC", str(netrc))
    assert tracking.wandb_mode() == "offline"  # never a login prompt
    netrc.write_text("machine api.wandb.ai login user password k\n")  # `wandb login`
    assert tracking.wandb_mode() is None  # W&B decides: online
    netrc.write_text("")
    monkeypatch.setenv("WANDB_API_KEY", "k")
    assert tracking.wandb_mode() is None
    monkeypatch.delenv("WANDB_API_KEY")
    monkeypatch.setenv("WANDB_MODE", "disabled")  # honoured as set
    assert tracking.wandb_mode() is None


def test_a_fresh_start_into_old_event_files_replaces_them(tmp_path):
    """Retraining a directory from scratch (its checkpoints deleted, tb/ kept): the new
    session's events purge the old ones (purge_step 0); hparams are written again."""
    from collections import namedtuple

    import numpy as np

    chunk = namedtuple("chunk", "critic_loss actor_loss q")
    s = tiny_settings()
    record = {"settings": {k: list(v) if isinstance(v, tuple) else v for k, v in s.items()},
              "runs": [{"run": 0, "grid": 0, "seed": 0}]}
    for value in (1.0, 2.0):  # two fresh trainings of the same directory
        t = tracking.make(["tensorboard"], tmp_path)
        t.start(record)
        rows = [[0, 0, 152, 1, value, 38, 1]]
        t.log_chunk(160, rows, [], chunk(*(np.full((1, 40), value) for _ in range(3))))
        t.close()
    tb = tracking.read_scalars(tmp_path / "tb")["run000_seed0"]
    assert tb["train/episode_return"] == [(152, 2.0)]
    assert [v for _, v in tb["loss/critic"]] == [2.0] * 17  # windows from warm-up on
    assert tracking.read_hparams(tmp_path / "tb")["run000_seed0"]["seed"] == 0.0
