"""Configuration: one settings object, read from ``VTRAINER_*`` environment variables.

Every command-line flag that names a path or a knob defaults to the field here, so
``VTRAINER_LAKE=/srv/lake vtrainer nightly`` and ``vtrainer nightly --lake /srv/lake`` agree.
Operational settings only (paths, limits, modes, timeouts): every number that changes an
analysis result is in :mod:`pipeline.config`.

Public API
----------
- :class:`Settings` : the fields, each with its description (``VTRAINER_<FIELD>``).
- :func:`get_settings` : the settings of the environment; a bad value raises
  :class:`SettingsError` naming the variable, the value and the rule, in one line.
- :func:`parse_mode` : permission bits as people write them (``660``, ``0660``, ``0o660``).
"""

from __future__ import annotations

import re
from pathlib import Path

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from pipeline.config import FPS_RANGE
from pipeline.errors import PipelineError

__all__ = ["ENV_PREFIX", "Settings", "SettingsError", "get_settings", "parse_mode"]

ENV_PREFIX = "VTRAINER_"
_MODE = re.compile(r"(?:0[oO]?)?([0-7]{1,4})")


class SettingsError(PipelineError):
    """A ``VTRAINER_*`` value is malformed or out of range (``vtrainer`` prints it as one line)."""


def parse_mode(value, *, name: str, owner: int) -> int:
    """Permission bits from an int or from octal text as people write it: ``660``, ``0660``,
    ``0o660`` all mean ``0o660``. Refuses bits above 0o777, any bit for "other users" (patient
    data is owner and group only) and modes without the ``owner`` bits the writer needs."""
    if isinstance(value, bool):
        raise ValueError(f"{value!r} is not a permission mode")
    if isinstance(value, str):
        m = _MODE.fullmatch(value.strip())
        if not m:
            raise ValueError(f"{value!r} is not an octal permission mode such as 660 or 0o660")
        mode = int(m.group(1), 8)
    elif isinstance(value, int):
        mode = value
    else:
        raise ValueError(f"{value!r} is not a permission mode")
    if not 0 <= mode <= 0o777:
        raise ValueError(f"{oct(mode)} is not a permission mode (0o000 to 0o777; octal text such as 660 is read as octal)")
    if mode & 0o007:
        raise ValueError(f"{oct(mode)} would let every user of the machine read or change patient data; "
                         "give owner and group bits only, e.g. 0o660 for files and 0o770 for folders")  # fmt: skip
    if mode & owner != owner:
        raise ValueError(f"{oct(mode)} lacks the owner bits {oct(owner)} the nightly job needs to write")
    return mode


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="ignore")

    data_dir: Path = Field(Path("data"), description="Root of the default inbox, templates, lake and warehouse (reports and the Prefect home go beside the warehouse).")
    inbox: Path | None = Field(None, description="Folder of new recordings: <inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].bvh.")
    templates: Path | None = Field(None, description="Template library: one <exercise>.bvh per exercise, optional <exercise>.toml sidecar.")
    lake: str | None = Field(None, description="Parquet lake root: a local path or an fsspec URL (file:///srv/lake, s3://bucket/lake; see docs/operations.md).")
    warehouse: Path | None = Field(None, description="DuckDB warehouse file.")
    reports: Path | None = Field(None, description="Folder for HTML reports (default: a 'reports' folder beside the warehouse).")
    site: Path | None = Field(None, description="Folder of the clinic site (index.html, a page per patient, the session reports); default: site/ beside the warehouse.")
    nightly_site: bool = Field(True, description="Whether the nightly job (re)writes the clinic site after loading the warehouse (--site / --no-site).")
    analysis_config: Path | None = Field(None, description="TOML file of analysis settings overriding the model's (pipeline.config.load_config); `vtrainer config` prints the current ones.")
    workers: int = Field(2, ge=1, le=1024, description="Dask worker processes on the local cluster.")
    dask_address: str | None = Field(None, description="Address of an existing Dask scheduler (tcp://host:8786) to use instead of a local cluster.")
    dask_connect_timeout_s: float = Field(20.0, gt=0, le=3600, description="Seconds to wait for the scheduler at dask_address before the night stops with a one-line error.")
    max_bytes: int = Field(512 * 1024 * 1024, gt=0, description="BVH files larger than this are refused (counted while reading, never from stat).")
    min_fps: float = Field(FPS_RANGE[0], gt=0, description="Recordings slower than this many frames per second (Frame Time above 1/min_fps s) are ingest errors.")
    max_fps: float = Field(FPS_RANGE[1], gt=0, description="Recordings faster than this many frames per second are ingest errors.")
    analysis_memory_mb: int | None = Field(None, gt=0, description="Memory budget of one session's analysis, MiB, estimated from its frames and the library's before it runs; over it the session gets an analysis error row. Default: half the machine's memory per local worker.")
    analysis_timeout_s: float = Field(1800.0, gt=0, description="Time budget of one session's analysis, seconds; over it the session gets an analysis error row (on the local cluster a worker stuck in compiled code is restarted a minute later).")
    backlog_per_night: int = Field(200, ge=0, description="Sessions whose stored analysis is an older version (a new template, setting or analysis code) re-analysed per night, newest first, after tonight's new sessions; the rest keep their results and wait for the next nights. 0: none.")
    warehouse_wait_s: float = Field(1800.0, ge=0, description="How long the night's warehouse load waits, with a logged back-off, for readers (vtrainer sql, duckdb -readonly) holding the file before it gives up (the lake keeps the results; the next night loads them).")
    lock_wait_s: float = Field(0.0, ge=0, description="How long a night waits for another night on the same lake or warehouse to finish; 0: exit at once with a one-line message (status 75).")
    ephemeral_api: bool = Field(False, description="Without PREFECT_API_URL, start a temporary Prefect API for the night (run history in the Prefect home) instead of running the steps on Dask alone.")
    prefect_start_s: int = Field(180, gt=0, le=3600, description="Seconds a temporary Prefect API may take to start (tried twice) when ephemeral_api is on.")
    prefect_home: Path | None = Field(None, description="Prefect's home (its profile and database) when PREFECT_HOME is not set (default: a 'prefect' folder beside the warehouse, ./data/prefect with the default paths).")
    file_mode: int = Field(0o660, description="Permission bits of lake, warehouse and report files, octal (660 or 0o660); owner and group only.")
    dir_mode: int = Field(0o770, description="Permission bits of lake, warehouse and report folders, octal (770 or 0o770); owner and group only.")

    @field_validator("file_mode", mode="before")
    @classmethod
    def _file_mode(cls, v):
        return parse_mode(v, name="file_mode", owner=0o600)

    @field_validator("dir_mode", mode="before")
    @classmethod
    def _dir_mode(cls, v):
        return parse_mode(v, name="dir_mode", owner=0o700)

    @model_validator(mode="after")
    def _fps_range(self):
        if not self.min_fps < self.max_fps:
            raise ValueError(f"min_fps={self.min_fps:g} must be below max_fps={self.max_fps:g}")
        return self

    @property
    def fps_range(self) -> tuple[float, float]:
        return (self.min_fps, self.max_fps)

    def path(self, name: str) -> Path | str:
        """The configured path ``name`` (inbox, templates, lake, warehouse, reports, site) or its
        default; the site's is the folder ``site`` beside the warehouse.

        A lake given as an fsspec URL (``s3://bucket/lake``) is returned as that string. The
        reports folder defaults to ``reports`` beside the warehouse."""
        value = getattr(self, name)
        if name == "site" and value is None:
            return Path(self.path("warehouse")).parent / "site"
        if value is not None:
            if name == "lake":
                from pipeline.storage import lake_root

                return lake_root(value)
            return Path(value)
        if name == "reports":
            return self.reports_beside(self.path("warehouse"))
        default = {"inbox": "inbox", "templates": "templates", "lake": "lake", "warehouse": "clinic.duckdb"}[name]
        return self.data_dir / default

    def reports_beside(self, warehouse) -> Path:
        """The reports folder for ``warehouse``: ``VTRAINER_REPORTS`` when set, else its folder's ``reports``."""
        return Path(self.reports) if self.reports is not None else Path(warehouse).parent / "reports"

    def prefect_home_path(self, warehouse=None) -> Path:
        """Prefect's home: ``VTRAINER_PREFECT_HOME``, else ``prefect`` beside ``warehouse`` (the
        configured one by default)."""
        if self.prefect_home is not None:
            return Path(self.prefect_home)
        return Path(warehouse if warehouse is not None else self.path("warehouse")).parent / "prefect"


def _one_line(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = "_".join(str(p) for p in err.get("loc", ()) if p != "__root__")
        where = f"{ENV_PREFIX}{loc.upper()}" if loc else "settings"
        value = err.get("input")
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        shown = f"={value!r}" if loc and not isinstance(value, dict) else ""
        parts.append(f"{where}{shown}: {msg}")
    return "bad setting: " + "; ".join(parts)


def get_settings(**overrides) -> Settings:
    """The settings of the environment (``VTRAINER_*``), with ``overrides`` applied.

    Raises
    ------
    SettingsError
        a value is malformed or out of range; the message names the variable, the value and
        the rule, in one line.
    """
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        raise SettingsError(_one_line(exc)) from None
