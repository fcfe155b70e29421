"""HMMParams checks its invariants and cannot be changed in place."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from introspect.errors import ModelError
from introspect.hmm import HMMParams

PI = np.array([1.0, 0.0])
A = np.array([[0.9, 0.1], [0.0, 1.0]])
E = np.array([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])


def test_valid_params_are_copied_and_read_only() -> None:
    transmat = A.copy()
    params = HMMParams(PI, transmat, E)
    transmat[0, 0] = 0.5  # the caller's array is not the model's
    assert params.transmat[0, 0] == 0.9
    assert params.n_states == 2
    assert params.n_symbols == 3
    for array in (params.startprob, params.transmat, params.emissionprob):
        assert not array.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.transmat = A  # type: ignore[misc]
    changed = dataclasses.replace(params, transmat=np.eye(2))
    assert changed.transmat[0, 1] == 0.0
    assert not changed.transmat.flags.writeable
    assert params.equals(HMMParams(PI, A, E))
    assert not params.equals(changed)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"startprob": np.array([0.5, 0.6])}, "startprob must sum to 1; it sums to 1.1"),
        ({"startprob": np.ones((2, 1))}, "startprob must be a 1-D array; got shape"),
        ({"transmat": np.array([[0.9, 0.2], [0.0, 1.0]])}, "row 0 sums to 1.1"),
        ({"transmat": np.array([[1.1, -0.1], [0.0, 1.0]])}, r"non-negative; got .*-0.1.* \(0, 1\)"),
        ({"transmat": np.eye(3)}, r"transmat must have shape \(2, 2\)"),
        ({"emissionprob": np.array([[np.nan, 1.0], [0.0, 1.0]])}, "finite"),
        ({"emissionprob": np.ones((3, 1))}, r"emissionprob must have shape \(2, n_symbols\)"),
        ({"emissionprob": np.array([[0.5, 0.5], [0.5, 0.4]])}, "row 1 sums to 0.9"),
        ({"startprob": np.array(["a", "b"])}, "array of probabilities"),
        (
            {"startprob": np.zeros(0), "transmat": np.zeros((0, 0))},
            "startprob is empty .* at least one state",
        ),
    ],
)
def test_invalid_params_raise_model_error(kwargs: dict[str, object], match: str) -> None:
    values: dict[str, object] = {"startprob": PI, "transmat": A, "emissionprob": E, **kwargs}
    with pytest.raises(ModelError, match=match):
        HMMParams(**values)  # type: ignore[arg-type]


def test_row_sums_within_tolerance_are_accepted() -> None:
    HMMParams(PI, A + np.array([[1e-9, 0.0], [0.0, 0.0]]), E)
    with pytest.raises(ModelError):
        HMMParams(PI, A + np.array([[1e-7, 0.0], [0.0, 0.0]]), E)
