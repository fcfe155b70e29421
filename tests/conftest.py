"""Shared fixtures: the default simulated data set and a model fitted on it, made once."""

from __future__ import annotations

import pytest

from introspect.model import BehaviourModel
from introspect.simulate import simulate
from introspect.trajectories import Trajectories


@pytest.fixture(scope="session")
def default_set() -> Trajectories:
    """The default 58-run set (seed 1), generated once per session."""
    return simulate(n_runs=58, seed=1, n_jobs=2)


@pytest.fixture(scope="session")
def default_model(default_set: Trajectories) -> BehaviourModel:
    """The default model fitted on the default set with seed 1."""
    return BehaviourModel(random_state=1).fit(default_set)
