"""The settings table (lapjax/train/settings.py): each key declared once, and what the
table says is what the builders, the validator and docs/INPUTS.md do."""

import dataclasses
import math
from pathlib import Path

import pytest

from lapjax.agents.ddpg import NetworkSpec, UpdateHParams
from lapjax.errors import InputError
from lapjax.train import presets, program, settings

INPUTS = Path(__file__).resolve().parents[1] / "docs" / "INPUTS.md"


def test_docs_inputs_tables_are_the_table():
    """docs/INPUTS.md's key table is written from KEYS; edit the table, then run
    ``python -m lapjax.train.settings``."""
    text = INPUTS.read_text()
    block = settings.DOC_BEGIN + text.split(settings.DOC_BEGIN, 1)[1].split(settings.DOC_END)[0] \
        + settings.DOC_END
    assert block == settings.markdown(), "docs/INPUTS.md drifted: python -m lapjax.train.settings"
    for key in settings.KEYS:
        assert f"| `{key.name}` |" in block


def test_destinations_are_the_dataclass_fields():
    fields = lambda cls: [f.name for f in dataclasses.fields(cls)]  # noqa: E731
    assert set(settings.keys_to("network", "ddpg")) == (
        set(fields(NetworkSpec)) - {"bn_momentum"} | {"exploration"})
    assert set(settings.keys_to("update", "ddpg")) == set(fields(UpdateHParams))
    from lapjax.agents import registry
    for agent in settings.AGENTS:  # every agent's numeric struct is its update rows
        cls = registry.module(agent).HParams
        assert set(settings.keys_to("update", agent)) == set(fields(cls)), agent
    assert set(settings.AGENTS) == set(registry.names())
    assert set(settings.keys_to("config")) <= set(fields(program.TrainConfig))
    assert set(settings.keys_to("hparams")) == set(fields(program.HParams)) - {
        "update", "horizon", "env", "frozen"}
    assert settings.ENV_KEYS == {"env." + f for f in settings.env_fields()}
    assert len(settings.TABLE) == len(settings.KEYS)  # no key twice


def test_presets_are_the_defaults_with_changes():
    assert presets.PAPER == settings.defaults()
    for name, s in presets.PRESETS.items():
        assert set(s) <= set(settings.TABLE), name
        assert settings.validate(s) == {**s, "hidden": tuple(s["hidden"])}


_BASE = {**presets.preset("fast"), "total_steps": 4096, "chunk_steps": 1024, "num_envs": 4,
         "batch_size": 8, "buffer_size": 4096, "warmup_steps": 8}


# a valid value other than the base setting's, per type (for the destination checks)
def _other(key: settings.Key):
    now = settings.value(_BASE, key.name)
    if key.type == "bool":
        return not now
    if key.type == "choice":
        return next(c for c in key.choices if c != now)
    if key.type == "int":
        return now + 1
    if key.type == "layers":
        return (32, 16, 8)
    return {"tau": 0.5, "gamma": 0.5, "ou_theta": 0.5}.get(key.name, 0.25)


@pytest.mark.parametrize("name", settings.keys_to("network", "ddpg") + settings.keys_to("config"))
def test_a_static_key_goes_where_the_table_says(name):
    key = settings.TABLE[name]
    v = _other(key)
    s = {**_BASE, name: v}
    if name == "action_smoothing":
        s["batch_norm"] = False
    if name == "n_step":
        s["replay"] = "her"
    cfg = program.build_config(s)
    where = cfg if key.dest != "network" else cfg.network if name == "exploration" else \
        cfg.network.network
    assert getattr(where, name) == v


@pytest.mark.parametrize("name", settings.keys_to("update", "ddpg") + settings.keys_to("hparams"))
def test_a_numeric_key_goes_where_the_table_says(name):
    from lapjax.train.program import build_env

    key = settings.TABLE[name]
    v = _other(key)
    runs = program.run_table(_BASE, [{name: v}])
    hp = program.build_hparams(_BASE, build_env(_BASE), runs)
    leaf = getattr(hp.update if key.dest == "update" else hp, name)
    assert float(leaf[0]) == pytest.approx(v)
    # a run without the key in its grid point takes the setting's value (an optional key
    # the setting leaves out: the table's default)
    hp0 = program.build_hparams(_BASE, build_env(_BASE), program.run_table(_BASE, [{}]))
    leaf0 = getattr(hp0.update if key.dest == "update" else hp0, name)
    assert float(leaf0[0]) == pytest.approx(float(settings.value(_BASE, name)))


@pytest.mark.parametrize("key", [k for k in settings.KEYS if k.type == "int"], ids=lambda k: k.name)
def test_integer_bounds_are_enforced(key):
    s = presets.preset("fast")
    with pytest.raises(InputError, match=rf"^{key.name}: got {key.lo - 1}, allowed >= {key.lo}$"):
        settings.validate({**s, key.name: key.lo - 1})
    # above the upper bound: the bound, or first a cross-field rule naming the key's limit
    # (n_step and train_episode_length <= episode_length, action_layer <= len(hidden),
    # num_envs <= buffer_size)
    cross = {"n_step", "train_episode_length", "action_layer", "num_envs"}
    want = (rf"^{key.name}: got {key.hi + 1}, allowed <= {key.hi}$" if key.name not in cross
            else rf"^({key.name}|buffer_size): got ")
    with pytest.raises(InputError, match=want):
        settings.validate({**s, key.name: key.hi + 1})
    with pytest.raises(InputError, match=rf"^{key.name}: got 1.5, allowed an integer$"):
        settings.validate({**s, key.name: 1.5})


@pytest.mark.parametrize("key", [k for k in settings.KEYS if k.bounds], ids=lambda k: k.name)
def test_float_bounds_are_enforced(key):
    """Every bound refuses a value just outside it and accepts its edge values."""
    s = {**presets.preset("fast"), "action_smoothing": True, "batch_norm": False,
         "stop_at_success": 0.5}  # stop_at_ratio > 0 needs it
    for b in key.bounds:
        edges = [x for x in (-math.pi, -1.0, 0.0, 1.0, math.pi) if b.ok(x)]
        outside = [x for x in (-4.0, -1e-3, 0.0, 1.0, 1.001, 4.0) if not b.ok(x)]
        assert outside, (key.name, b.text)
        for x in outside:
            with pytest.raises(InputError, match=rf"^{key.name}: got "):
                settings.validate({**s, key.name: x})
        for x in edges:
            if all(other.ok(x) for other in key.bounds) and key.name not in ("env.init_low", "env.init_high"):
                settings.validate({**s, key.name: x})


def test_value_falls_back_to_the_table_and_the_env():
    assert settings.value({}, "n_step") == 1
    assert settings.value({"n_step": 3}, "n_step") == 3
    assert settings.value({}, "env.max_step") == 0.05
    assert settings.canonical({"n_step": 1, "run_block": 0, "seeds": 2}) == {"seeds": 2}
