"""companion.errors: every error pickles back to itself (a worker process hands errors back to the
service or the bench; one that does not unpickle breaks the whole process pool)."""

from __future__ import annotations

import pickle

import pytest

from companion import errors


@pytest.mark.parametrize(
    "exc",
    [
        errors.CompanionError("x"),
        errors.InputError("bad"),
        errors.ProfileError("p.yaml: field"),
        errors.ParameterError("range_m", "must be > 0, got -1.0"),
        errors.TracksFileError("t.csv", "not a number", line=3, field="x_m"),
        errors.TracksFileError("t.csv", "empty"),
        errors.SolverError("cbc"),
        errors.EndpointError("udpin:x"),
        errors.ProtocolError("crc"),
    ],
    ids=lambda e: type(e).__name__,
)
def test_errors_pickle(exc: errors.CompanionError) -> None:
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is type(exc) and str(back) == str(exc)
    assert vars(back) == vars(exc)
