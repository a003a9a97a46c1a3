"""``vtrainer nightly``: ingest the inbox, analyse what is new, load the warehouse.

Runs one night now (:func:`flows.night.run_nightly`): its steps on a local Dask cluster,
without a Prefect server, unless ``PREFECT_API_URL`` names one (checked to answer) or
``VTRAINER_EPHEMERAL_API=true`` asks for a temporary one. Before anything starts, the paths
are checked (inbox and templates are folders, the lake and the warehouse's folder can be
written) and a one-line error names what is wrong.

Exit status: 0 when the night's work completed and some of its input succeeded (files that fail to ingest are data problems,
recorded in ``ingest_errors``; analyses that fail are recorded in ``analysis_errors``); 1 when
the template library could not be loaded, every input failed (every inbox file an ingest error,
or every analysis tried tonight failed, with at least one), the night was stopped (the lake cannot be written,
the warehouse stayed busy, the Dask scheduler or Prefect API does not answer) or an analysis
failed without being recorded (tried again next night); 2 for bad paths or options; 75 when
another night holds the same lake or warehouse.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from flows.commands._common import add_warehouse_argument
from pipeline.storage import lake_root

__all__ = ["absolute", "add_parser", "add_common_options", "flow_parameters", "quiet_prefect", "run"]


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
    p.add_argument("--backlog", type=int, default=None, metavar="N",
                   help="re-analyse at most N sessions a night whose stored analysis is an older version (a new "
                        "template, setting or release), newest first, after tonight's new ones "
                        "(default: $VTRAINER_BACKLOG_PER_NIGHT or 200)")
    p.add_argument("--reports", action="store_true",
                   help="also write one HTML progress report per patient and one session report per session analysed "
                        "tonight (to $VTRAINER_REPORTS, else a 'reports' folder beside the warehouse)")  # fmt: skip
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
        # absolute against this process's working directory: workers (on another machine, or
        # started in another folder) never see the caller's cwd
        v = getattr(args, name, None)
        return absolute(v if v is not None else s.path(name))

    workers = args.workers if args.workers is not None else s.workers
    if not 1 <= workers <= 1024:
        from flows.commands._common import CommandError

        raise CommandError(f"--workers={workers}, must be 1 to 1024")
    warehouse = pick("warehouse")
    backlog = getattr(args, "backlog", None)
    if backlog is not None and backlog < 0:
        from flows.commands._common import CommandError

        raise CommandError(f"--backlog={backlog}, must be 0 or more")
    return {
        "inbox": pick("inbox"),
        "templates": pick("templates"),
        "lake": pick("lake"),
        "warehouse": warehouse,
        "workers": int(workers),
        "dask_address": args.dask_address or s.dask_address,
        "reports": bool(args.reports),
        "model": "paper" if args.paper else "default",
        "reports_dir": str(s.reports_beside(warehouse)),
        "config": str(cfg) if (cfg := getattr(args, "config", None) or s.analysis_config) is not None else None,
        "site": s.nightly_site if getattr(args, "site", None) is None else bool(args.site),
        "site_dir": str(s.site) if s.site is not None else None,
        "backlog": s.backlog_per_night if backlog is None else int(backlog),
        **({"hooks": hooks} if (hooks := getattr(args, "test_hooks", None)) else {}),
    }


def absolute(path) -> str:
    """``path`` made absolute against the current working directory (``..`` folded, symbolic
    links kept); an fsspec URL (``s3://...``) is returned unchanged."""
    from pipeline.storage import is_url

    return str(path) if is_url(path) else os.path.abspath(os.fspath(path))


def quiet_prefect(settings=None, *, warehouse=None) -> None:
    """Keep Prefect's and Dask's console chatter down, and Prefect's home beside the warehouse
    (environment wins when set). Call before prefect is imported."""
    from flows.runtime import prefect_home_default, quiet_defaults
    from flows.settings import get_settings

    settings = settings or get_settings()
    prefect_home_default(settings.prefect_home_path(warehouse), dir_mode=settings.dir_mode)
    quiet_defaults()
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
    # a test's flows.night.NightHooks as JSON (a night killed mid-analysis, a worker that dies)
    p.add_argument("--test-hooks", type=_hooks, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def _hooks(text: str) -> dict:
    """``--test-hooks`` JSON, checked against :class:`flows.night.NightHooks`."""
    import json

    from flows.night.hooks import NightHooks

    try:
        return NightHooks.from_dict(json.loads(text)).to_dict()
    except (ValueError, TypeError) as exc:
        raise argparse.ArgumentTypeError(f"--test-hooks={text!r}: {exc}") from None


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
    problem = writable_folder(wh.parent, "the warehouse's folder")
    if problem:
        return problem
    from pipeline.storage import LakeFS

    lake = LakeFS(params["lake"])
    if lake.local:
        return writable_folder(Path(lake.root), "the lake")
    return None


def writable_folder(folder: Path, what: str) -> str | None:
    """None when a file can be created in ``folder`` (or in its nearest existing parent, when
    the night would create it), else the problem in one line. Tried for real, with a temporary
    file, so it holds for root and for read-only mounts alike."""
    import tempfile

    probe = Path(folder)
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        return f"{what} {str(folder)!r} cannot be created: {str(probe)!r} is a file"
    try:
        with tempfile.NamedTemporaryFile(dir=probe, prefix=".vtrainer-probe-"):
            pass
    except OSError as exc:
        return f"{what} {str(folder)!r} is not writable: {exc.strerror or exc} (checked before the night starts)"
    return None


def run(args: argparse.Namespace) -> int:
    from flows.settings import get_settings

    settings = get_settings()
    params = flow_parameters(args)
    problem = check_paths(params)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    from flows.lock import EXIT_LOCKED, NightLockedError, night_lock

    try:
        # the lock first, before prefect and dask are imported (seconds on a busy machine), so a
        # second night refuses at once; run_nightly takes it again for free
        with night_lock(params["warehouse"], params["lake"], wait_s=settings.lock_wait_s,
                        file_mode=settings.file_mode, dir_mode=settings.dir_mode, log=print):  # fmt: skip
            quiet_prefect(settings, warehouse=params["warehouse"])
            from flows.night import run_nightly

            summary = run_nightly(**params)
    except NightLockedError as exc:
        print(f"nightly: {exc}", file=sys.stderr)
        return EXIT_LOCKED
    from flows.night import every_input_failed, summary_ok

    if getattr(args, "json", False):
        import json

        print(json.dumps({k: v for k, v in summary.items() if k != "analysed_sessions"}, default=str))
    if summary.get("fatal"):
        print(f"error: {summary['fatal']}", file=sys.stderr)
        return 1
    reason = every_input_failed(summary)
    if reason is not None:
        print(f"nightly: {reason}", file=sys.stderr)
        return 1
    if not summary_ok(summary):
        print("nightly: finished with problems (see above)", file=sys.stderr)
        return 1
    return 0
