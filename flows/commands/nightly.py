"""``vtrainer nightly``: ingest the inbox, analyse what is new, load the warehouse.

Runs :func:`flows.nightly.nightly_flow` once, now, without a Prefect server (a temporary
local API is started for the run unless ``PREFECT_API_URL`` names a real one). Exit status
0 when the night's work completed (files that fail to ingest are data problems, recorded in
``ingest_errors``), 1 when the template library could not be loaded or an analysis failed.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from flows.commands._common import add_warehouse_argument
from pipeline.storage import lake_root

__all__ = ["add_parser", "add_common_options", "flow_parameters", "quiet_prefect", "run"]


def add_common_options(p: argparse.ArgumentParser) -> None:
    """The flow's options, shared by ``nightly``, ``serve`` and ``demo``."""
    p.add_argument("--inbox", type=Path, default=None, help="inbox folder (default: $VTRAINER_INBOX or ./data/inbox)")
    p.add_argument("--templates", type=Path, default=None, help="template library folder (default: $VTRAINER_TEMPLATES or ./data/templates)")
    p.add_argument("--lake", type=lake_root, default=None, help="Parquet lake root, a path or an fsspec URL such as s3://bucket/lake (default: $VTRAINER_LAKE or ./data/lake)")
    add_warehouse_argument(p)
    p.add_argument("--workers", type=int, default=None, help="local Dask worker processes (default: $VTRAINER_WORKERS or 2)")
    p.add_argument("--dask-address", default=None, metavar="ADDR", help="use the Dask scheduler at ADDR (tcp://host:8786) instead of a local cluster")
    p.add_argument("--paper", action="store_true", help="analyse with the paper's model instead of the measured default")
    p.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                   help="analysis settings overriding the model's (see `vtrainer config`; default: $VTRAINER_ANALYSIS_CONFIG); "
                        "a changed setting re-analyses every session once")
    p.add_argument("--reports", action="store_true", help="also write one HTML progress report per patient (to $VTRAINER_REPORTS or ./data/reports)")
    p.add_argument("--site", action=argparse.BooleanOptionalAction, default=None,
                   help="(re)write the clinic site after the load: site/ beside the warehouse or $VTRAINER_SITE "
                        "(default: on, $VTRAINER_NIGHTLY_SITE)")  # fmt: skip


def flow_parameters(args: argparse.Namespace, *, data_dir: Path | None = None) -> dict:
    """Flow keyword arguments from the parsed options and :mod:`flows.settings`."""
    from flows.settings import get_settings

    s = get_settings()
    if data_dir is not None:
        s = s.model_copy(update={"data_dir": Path(data_dir)})

    def pick(name: str) -> str:
        v = getattr(args, name, None)
        return str(v if v is not None else s.path(name))

    workers = args.workers if args.workers is not None else s.workers
    if workers < 1:
        raise SystemExit(f"error: --workers={workers}, must be at least 1")
    return {
        "inbox": pick("inbox"),
        "templates": pick("templates"),
        "lake": pick("lake"),
        "warehouse": pick("warehouse"),
        "workers": int(workers),
        "dask_address": args.dask_address or s.dask_address,
        "reports": bool(args.reports),
        "model": "paper" if args.paper else "default",
        "reports_dir": str(s.path("reports")),
        "config": str(cfg) if (cfg := getattr(args, "config", None) or s.analysis_config) is not None else None,
        "site": s.nightly_site if getattr(args, "site", None) is None else bool(args.site),
        "site_dir": str(s.site) if s.site is not None else None,
    }


def quiet_prefect() -> None:
    """Keep Prefect's and Dask's console chatter down (environment wins when set)."""
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("PREFECT_SERVER_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "nightly",
        help="run the nightly job now: inbox -> lake -> analysis -> warehouse",
        description=(
            "Ingest <inbox>/<patient_id>/<YYYY-MM-DD>[_<anything>].bvh recordings into the lake, "
            "analyse every session the current template library has not seen (in parallel on a "
            "local Dask cluster or --dask-address), and load the DuckDB warehouse in one "
            "transaction per batch. Safe to rerun: known files are skipped by content hash."
        ),
    )
    add_common_options(p)
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object at the end")
    p.set_defaults(func=run)


def check_paths(params: dict) -> str | None:
    """What is wrong with the night's paths before any work starts, or None."""
    inbox, templates, wh = Path(params["inbox"]), Path(params["templates"]), Path(params["warehouse"])
    if not inbox.is_dir():
        return f"inbox {str(inbox)!r} is not a folder (set --inbox or VTRAINER_INBOX; `vtrainer demo` makes one)"
    if not templates.is_dir():
        return f"template library {str(templates)!r} is not a folder (set --templates or VTRAINER_TEMPLATES)"
    if params.get("config") is not None:
        from pipeline.config import load_config
        from pipeline.errors import ParameterError

        try:
            load_config(params["config"], model=params["model"])
        except ParameterError as exc:
            return str(exc)
    if wh.is_dir():
        return f"warehouse {str(wh)!r} is a folder; give the DuckDB file's path (e.g. {str(wh / 'clinic.duckdb')!r})"
    if wh.is_file():
        with open(wh, "rb") as fh:
            head = fh.read(16)
        if len(head) >= 12 and head[8:12] != b"DUCK":
            return f"warehouse {str(wh)!r} is not a DuckDB file"
    return None


def run(args: argparse.Namespace) -> int:
    quiet_prefect()
    params = flow_parameters(args)
    problem = check_paths(params)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    from flows.nightly import run_nightly

    summary = run_nightly(**params)
    if getattr(args, "json", False):
        import json

        print(json.dumps({k: v for k, v in summary.items() if k != "analysed_sessions"}, default=str))
    ok = summary["library_error"] is None and summary["analysis_failed"] == 0
    if not ok:
        print("nightly: finished with problems (see above)", file=sys.stderr)
    return 0 if ok else 1
