"""The scorer's loader registry: trained policies reach the scorer only through it."""

from __future__ import annotations

import pytest

from training.evaluation import evaluate as ev
from training.evaluation import loaders


@pytest.fixture
def registry(monkeypatch):
    """The registry with the built-in loaders, restored afterwards."""
    monkeypatch.setattr(loaders, "_LOADERS", list(loaders.registered_loaders()))
    return loaders


def test_the_built_in_trainers_register_their_loaders(registry):
    assert [loader.name for loader in registry.registered_loaders()] == ["rllib-checkpoint", "sb3-run", "linear-guidance"]


def test_a_registered_loader_is_asked_and_its_policy_scored_by_name(registry):
    stub = object()
    registry.register_loader(registry.PolicyLoader("stub", lambda spec: spec.startswith("stub:"),
                                                   lambda spec: stub, lambda: "a stub: spec"))
    assert ev.resolve_policy("stub:anything") is stub
    assert ev.resolve_policy("nominal").name == "nominal"  # baselines first
    with pytest.raises(ValueError, match=r"model must be an RLlib checkpoint, .*a stub: spec, or one of .*'nominal'"):
        ev.resolve_policy("no-such-run")


def test_a_loader_of_the_same_name_replaces_the_first_in_its_place(registry):
    first = registry.registered_loaders()[0]
    registry.register_loader(registry.PolicyLoader(first.name, lambda spec: False, first.load, first.describe))
    assert [loader.name for loader in registry.registered_loaders()] == ["rllib-checkpoint", "sb3-run", "linear-guidance"]
    assert not registry.registered_loaders()[0].recognises("anything")
    with pytest.raises(ValueError, match="PolicyLoader"):
        registry.register_loader("training.rl.loaders")
