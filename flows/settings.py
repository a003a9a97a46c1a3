"""Configuration: one settings object, read from ``VTRAINER_*`` environment variables.

Every command-line flag that names a path or a knob defaults to the field here, so
``VTRAINER_LAKE=/srv/lake vtrainer nightly`` and ``vtrainer nightly --lake /srv/lake`` agree.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings", "get_settings"]


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="VTRAINER_", extra="ignore")

    data_dir: Path = Field(Path("data"), description="Root of the default inbox, templates, lake and warehouse.")
    inbox: Path | None = Field(None, description="Folder of new recordings: <inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].bvh.")
    templates: Path | None = Field(None, description="Template library: one <exercise>.bvh per exercise, optional <exercise>.toml sidecar.")
    lake: str | None = Field(None, description="Parquet lake root: a local path or an fsspec URL (file:///srv/lake, s3://bucket/lake; see docs/operations.md).")
    warehouse: Path | None = Field(None, description="DuckDB warehouse file.")
    reports: Path | None = Field(None, description="Folder for HTML reports.")
    site: Path | None = Field(None, description="Folder of the clinic site (index.html, a page per patient, the session reports); default: site/ beside the warehouse.")
    nightly_site: bool = Field(True, description="Whether the nightly job (re)writes the clinic site after loading the warehouse (--site / --no-site).")
    analysis_config: Path | None = Field(None, description="TOML file of analysis settings overriding the model's (pipeline.config.load_config); `vtrainer config` prints the current ones.")
    workers: int = Field(2, ge=1, description="Dask worker processes on the local cluster.")
    dask_address: str | None = Field(None, description="Address of an existing Dask scheduler (tcp://host:8786) to use instead of a local cluster.")
    max_bytes: int = Field(512 * 1024 * 1024, gt=0, description="BVH files larger than this are refused before they are read.")
    file_mode: int = Field(0o660, description="Permission bits of lake and warehouse files (owner and group only by default).")
    dir_mode: int = Field(0o770, description="Permission bits of lake and warehouse folders.")

    def path(self, name: str) -> Path | str:
        """The configured path ``name`` (inbox, templates, lake, warehouse, reports, site) or its
        default; the site's is the folder ``site`` beside the warehouse.

        A lake given as an fsspec URL (``s3://bucket/lake``) is returned as that string."""
        value = getattr(self, name)
        if name == "site" and value is None:
            return Path(self.path("warehouse")).parent / "site"
        if value is not None:
            if name == "lake":
                from pipeline.storage import lake_root

                return lake_root(value)
            return Path(value)
        default = {"inbox": "inbox", "templates": "templates", "lake": "lake", "warehouse": "clinic.duckdb", "reports": "reports"}[name]
        return self.data_dir / default


def get_settings() -> Settings:
    return Settings()
