"""pipeline.ids: one validator per identifier, the same rule for the lake and the warehouse;
and one error hierarchy under pipeline.errors.PipelineError."""

from __future__ import annotations

import re

import pytest

from pipeline.errors import ParameterError, PipelineError
from pipeline.ids import is_session_id, validate_session_id, validate_version

SID = "0123456789abcdef"
BAD_SIDS = ["", "../x", SID.upper(), SID + "\n", SID[:15], SID + "0", "a'; DROP TABLE sessions; --", None, 12345]
GOOD_VERSIONS = ["a", "v1", "2024.1", "3f9c0a1b2c3d-paper", "1.0+local", "_x", "-x", "x" * 128]
BAD_VERSIONS = ["", ".", "..", ".hidden", "a/b", "../x", "a b", "x" * 129, "v1\n", "é", None, 7]


def test_session_ids():
    assert validate_session_id(SID) == SID and is_session_id(SID)
    for bad in BAD_SIDS:
        assert not is_session_id(bad)
        with pytest.raises(ParameterError, match=re.escape(f"session_id={bad!r}, must be 16 lowercase hex digits")):
            validate_session_id(bad)


@pytest.mark.parametrize("version", GOOD_VERSIONS)
def test_good_versions(version):
    assert validate_version(version) == version


@pytest.mark.parametrize("version", BAD_VERSIONS)
def test_bad_versions(version):
    with pytest.raises(ParameterError, match=re.escape(f"analysis_version={version!r}, must be 1-128")):
        validate_version(version)


def test_lake_and_warehouse_share_the_rules(tmp_path):
    from pipeline import lake
    from warehouse import loader

    assert lake.validate_session_id is validate_session_id is loader.validate_session_id
    assert loader.validate_analysis_version is validate_version
    for v in GOOD_VERSIONS:
        assert lake.result_path(tmp_path, "recognitions", v, SID) == tmp_path / "results" / "recognitions" / v / f"{SID}.parquet"
    for v in BAD_VERSIONS:
        with pytest.raises(ParameterError, match="analysis_version="):
            lake.result_path(tmp_path, "recognitions", v, SID)
    with pytest.raises(ValueError, match="must be 16 lowercase hex digits"):  # ValueError as before
        lake.session_exists(tmp_path, SID + "\n")


def test_every_error_of_the_project_is_a_pipeline_error():
    from flows.commands._common import CommandError
    from flows.inbox import InboxError
    from warehouse.connection import SchemaMismatchError, WarehouseError
    from warehouse.loader import LoadError
    from warehouse.query import QueryError, ReadOnlyError, WarehouseNotFoundError

    for cls in (CommandError, InboxError, WarehouseError, LoadError, SchemaMismatchError, QueryError,
                ReadOnlyError, WarehouseNotFoundError):  # fmt: skip
        assert issubclass(cls, PipelineError), cls
    assert issubclass(InboxError, ValueError) and issubclass(WarehouseNotFoundError, FileNotFoundError)
    assert issubclass(ParameterError, ValueError)
