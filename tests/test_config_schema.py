"""The configuration schema: every key checked by it, and the reference docs generated from it."""

import dataclasses

import pytest

from training.rl.config import TrainConfig
from training.rl.config_schema import DOC_PATH, FIELDS, TABLES, render_markdown, table_defaults


def test_docs_are_generated_from_the_schema():
    assert DOC_PATH.read_text() == render_markdown(), (
        "docs/CONFIGURATION.md is stale: python -m training.rl.config_schema --write")


def test_schema_defaults_are_the_configuration_defaults():
    config = TrainConfig()
    for spec in FIELDS:
        if spec.key == "config_version":
            continue
        value = getattr(config, spec.key) if not spec.table else getattr(config, spec.table)[spec.key]
        if spec.key == "presets":  # left out: [scenario_preset]
            assert value == [config.scenario_preset]
        else:
            assert value == spec.default, spec.name
    top = {f.name for f in dataclasses.fields(TrainConfig)}
    assert top == {f.key for f in FIELDS if not f.table and f.key != "config_version"} | set(TABLES)


def _bad_values(spec):
    """Values outside what ``spec`` allows (each must be refused)."""
    bad = ["text", True] if spec.kind in ("int", "number") else []
    if spec.kind == "int":
        bad += [spec.low - 1, 2.5]
        if spec.high is not None:
            bad.append(spec.high + 1)
    if spec.kind == "number":
        bad += [float("nan"), float("inf")]
        if spec.low is not None:
            bad.append(spec.low if spec.low_open else spec.low - 1.0)
        if spec.high is not None:
            bad.append(spec.high + 0.5)
    if spec.kind == "bool":
        bad += [1, "true"]
    if spec.kind == "choice":
        bad += ["bogus", 1]
    if spec.kind == "string":
        bad += [3, ""]
    return bad


CHECKED = [f for f in FIELDS if f.kind != "checked" and f.key != "config_version"]


@pytest.mark.parametrize("spec", CHECKED, ids=lambda f: f.name)
def test_every_key_outside_its_range_is_refused_by_name(spec):
    bad = _bad_values(spec)
    assert bad
    for value in bad:
        change = {spec.table: {spec.key: value}} if spec.table else {spec.key: value}
        with pytest.raises(ValueError, match=f"{spec.name} must be"):
            TrainConfig(**change)


@pytest.mark.parametrize("table", TABLES)
def test_unknown_table_keys_are_refused_with_the_allowed_ones(table):
    with pytest.raises(ValueError, match=rf"\[{table}\] has unknown key\(s\) \['bogus'\]; allowed: "):
        TrainConfig(**{table: {"bogus": 1}})
    with pytest.raises(ValueError, match=rf"\[{table}\] must be a table"):
        TrainConfig(**{table: 3})
    assert TrainConfig(**{table: {}}).to_dict()[table] == {k: v for k, v in table_defaults(table).items()
                                                           if v is not None}
