"""The nightly job: inbox -> lake -> analysis -> warehouse -> reports and site, on Dask.

Public API
----------
- :func:`night` : one night, its steps in order under its lock (read it first: it is the map).
- :data:`nightly_flow` : :func:`night` as the Prefect flow (``vtrainer serve`` runs it, and
  ``vtrainer nightly`` when a Prefect API is configured); made, and prefect imported, on first use.
- :func:`run_nightly` : one night from plain Python: as the Prefect flow when an API is
  configured, else on Dask alone.
- :class:`NightlySummary`, :func:`summary_ok`, :func:`every_input_failed`, :class:`NightError`
  (:mod:`flows.night.summary`); :class:`NightHooks` (:mod:`flows.night.hooks`).

The layout
----------
- :mod:`flows.night.steps` : the steps (plan, ingest, analyse, load, reports, site), each a
  function of the :class:`~flows.night.steps.Night`;
- :mod:`flows.night.plans` : what the steps decide, as pure functions (unit-tested alone);
- :mod:`flows.night.tasks` : what runs on the workers (ingest, analyse) and the single writer;
- :mod:`flows.night.summary` : the summary and the steps' timing (``summary.stage(name)``);
- :mod:`flows.night.hooks` : what a test may ask a night to do, passed in.

What a night guarantees
-----------------------
Idempotent: a second run over the same inbox parses nothing, analyses nothing and leaves the
warehouse's contents unchanged. A run killed at any point (even ``kill -9``) leaves only whole
files behind (every writer renames into place) and an unchanged warehouse (the open transaction
is rolled back), so the next run finishes the work and ends equal to a clean run. Every write of
the night, the reports and the site included, is under its lock (:mod:`flows.lock`): a second
night on the same lake or warehouse exits at once. One bad file or session never stops the
night: it becomes its ``ingest_errors`` or ``analysis_errors`` row.

The Dask cluster is a :class:`distributed.LocalCluster` of ``workers`` single-threaded worker
processes (started by the first task: a night with nothing new starts none), or the scheduler at
``dask_address``. Workers need the lake and template paths (shared storage when they run on
other machines) and, for a Prefect flow, the Prefect API URL (docs/operations.md).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from flows.runtime import quiet_defaults

quiet_defaults()  # before prefect and distributed are imported (the environment wins when set)

from flows.night import steps  # noqa: E402
from flows.night.hooks import NightHooks  # noqa: E402
from flows.night.plans import tally_recognised  # noqa: E402
from flows.night.summary import NightError, NightlySummary, every_input_failed, say, summary_ok  # noqa: E402
from pipeline.config import MODELS  # noqa: E402  (the analysis models --paper picks between)
from pipeline.errors import PipelineError  # noqa: E402

__all__ = [
    "MODELS",
    "NightError",
    "NightHooks",
    "NightlySummary",
    "every_input_failed",
    "night",
    "nightly_flow",  # noqa: F822  (made on first use: the module's __getattr__)
    "run_nightly",
    "summary_ok",
]


def night(
    inbox: str,
    templates: str,
    lake: str,
    warehouse: str,
    *,
    workers: int = 2,
    dask_address: str | None = None,
    reports: bool = False,
    model: str = "default",
    reports_dir: str | None = None,
    config: str | None = None,
    prefect: bool = True,
    site: bool = False,
    site_dir: str | None = None,
    backlog: int | None = None,
    hooks: dict | None = None,
) -> dict:
    """One night: ingest the inbox, analyse what is new (then a share of the re-analysis
    backlog), load the warehouse, write the reports and the site; the summary as a dict.

    As :data:`nightly_flow` (``prefect=True``: tasks run as Prefect task runs on the
    :func:`flows.runtime.task_runner`) or as a local night without an API (``prefect=False``:
    the tasks' plain functions on :class:`flows.runtime.DaskRunner`). A problem that stops the
    night (another night holds the lock, the lake cannot be written, the warehouse stayed busy,
    the cluster cannot be reached) ends it with ``fatal`` set in the summary, never with a
    traceback.

    Parameters
    ----------
    inbox, templates, lake, warehouse : str
        paths (see :mod:`flows.settings`); ``lake`` may also be an fsspec URL
        (``s3://bucket/lake``, ``file:///srv/lake``; see :mod:`pipeline.storage`).
    workers : int
        worker processes of the local Dask cluster (ignored with ``dask_address``).
    dask_address : str, optional
        ``tcp://host:port`` of a running Dask scheduler to use instead.
    reports : bool
        also write one HTML progress report per patient and one session report per session
        analysed tonight into ``reports_dir`` (default: ``reports`` beside the warehouse).
    model : {"default", "paper"}
        the analysis model whose settings a ``config`` file overrides.
    config : str, optional
        a TOML file of :class:`~pipeline.config.AnalysisConfig` settings
        (:func:`pipeline.config.load_config`). A session is analysed again exactly when its
        stored analysis version (template library, these settings, the analysis code) differs
        from tonight's.
    prefect : bool
        run the tasks as Prefect task runs (a Prefect API must exist) or on Dask alone.
    site : bool
        (re)write the clinic site into ``site_dir`` (default: ``site/`` beside the warehouse)
        after the load: only pages whose content changed, and session reports of sessions whose
        rows changed (:func:`flows.site.build_site`). Off for a plain call; ``vtrainer nightly``,
        ``serve`` and ``demo`` turn it on unless ``--no-site`` or ``VTRAINER_NIGHTLY_SITE=0``.
    backlog : int, optional
        at most this many sessions analysed before at another version (a changed template,
        setting or analysis code) are re-analysed tonight, newest first, after the new ones;
        the rest keep their results and wait (default: ``VTRAINER_BACKLOG_PER_NIGHT``).
    hooks : dict, optional
        a test's :class:`NightHooks` as a dict (plain data: it travels to every worker).
    """
    from flows.lock import night_lock

    t_start = time.perf_counter()
    n = _open(inbox, templates, lake, warehouse, workers=workers, dask_address=dask_address, model=model,
              config=config, prefect=prefect, backlog=backlog, hooks=hooks)  # fmt: skip
    n.predraw = bool(site)  # the site copies the pages its workers drew while each analysis was in memory
    s = n.summary
    try:
        with night_lock(n.warehouse, n.lake_fs, wait_s=n.settings.lock_wait_s, file_mode=n.settings.file_mode,
                        dir_mode=n.settings.dir_mode, log=say):  # fmt: skip
            with s.stage("discover"):
                steps.plan(n)
            with n.runner() as runner:
                s.n_workers = len(runner.client.nthreads()) if dask_address else int(workers)
                with s.stage("ingest"):
                    steps.ingest(n, runner)
                with s.stage("analyse"):
                    steps.analyse(n, runner)  # tonight's new sessions; the backlog's submitted
                with s.stage("load"):
                    steps.load(n)
                with s.stage("analyse"):
                    more = steps.analyse_backlog(n, runner)
                if more:
                    with s.stage("load"):
                        steps.load(n)
                if prefect:
                    from flows.runtime import flush_worker_prefect

                    flush_worker_prefect(runner, say)
            if reports:
                with s.stage("reports"):
                    steps.reports(n, reports_dir)
            if site:
                with s.stage("site"):
                    steps.site(n, site_dir)
    except PipelineError as exc:  # another night holds the lock (a scheduled run), or one stopped this one
        s.fatal = str(exc)
    tally_recognised(s)
    s.task_seconds = dict(sorted(n.tasks.items()))
    s.seconds = time.perf_counter() - t_start
    say(s.format())
    return s.to_json()


def _open(inbox, templates, lake, warehouse, *, workers, dask_address, model, config, prefect, backlog, hooks) -> steps.Night:
    """The night's inputs: the analysis config, the settings, every path absolute against the
    caller's working directory before it reaches a worker (a ``dask worker`` elsewhere has its
    own); the lake's fsspec URL stays as it is."""
    from flows.settings import get_settings
    from pipeline.config import load_config
    from pipeline.errors import ParameterError
    from pipeline.storage import LakeFS

    if model not in MODELS:
        raise ParameterError(f"model={model!r}, must be one of {sorted(MODELS)}")
    cfg = load_config(config, model=model)
    settings = get_settings()
    inbox, templates, warehouse = (os.path.abspath(os.fspath(p)) for p in (inbox, templates, warehouse))
    lake_fs = LakeFS(lake)  # a path or an fsspec URL, resolved once; tasks get the string
    if lake_fs.local:
        lake_fs = LakeFS(os.path.abspath(lake_fs.root))
    summary = NightlySummary(prefect=prefect, time_budget_s=settings.analysis_timeout_s)
    hooks = hooks if isinstance(hooks, NightHooks) else NightHooks.from_dict(hooks)
    return steps.Night(
        inbox=Path(inbox), templates=templates, lake=str(lake_fs.root) if lake_fs.local else str(lake), lake_fs=lake_fs,
        warehouse=Path(warehouse), config=cfg, settings=settings, summary=summary, workers=int(workers),
        dask_address=dask_address, prefect=prefect,
        backlog=settings.backlog_per_night if backlog is None else int(backlog), hooks=hooks,
    )  # fmt: skip


#: The Prefect flow (``vtrainer serve`` runs it, and ``vtrainer nightly`` with an API): :func:`night`
#: itself, so the flow's parameters are the night's, with ``prefect=True``.
_FLOW = []


def __getattr__(name: str):
    """``nightly_flow``, made (and prefect imported) when first asked for: a night without an
    API, and its workers, never import prefect."""
    if name == "nightly_flow":
        if not _FLOW:
            from prefect import flow

            _FLOW.append(flow(name="vtrainer-nightly", log_prints=False, validate_parameters=True)(night))
        return _FLOW[0]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_nightly(inbox, templates, lake, warehouse, **options) -> dict:
    """Run one night from plain Python.

    With a Prefect API configured (``PREFECT_API_URL``, or a Prefect profile naming one: checked
    to answer) or ``VTRAINER_EPHEMERAL_API=true`` (a temporary local API started for the run,
    tried twice), the night runs as :func:`nightly_flow`; otherwise its steps run on Dask alone
    (:func:`night` with ``prefect=False``): no server to start, nothing left behind. The night
    lock is taken first, so a second night exits before it starts anything. Raises
    :class:`flows.lock.NightLockedError` or :class:`flows.runtime.RuntimeSetupError` (one line).
    """
    from flows.lock import night_lock, note_server
    from flows.runtime import configured_api_url, prefect_api
    from flows.settings import get_settings
    from pipeline.storage import LakeFS

    settings = get_settings()
    args = (str(inbox), str(templates), str(lake), str(warehouse))
    with night_lock(warehouse, LakeFS(str(lake)), wait_s=settings.lock_wait_s, file_mode=settings.file_mode,
                    dir_mode=settings.dir_mode, log=say):  # fmt: skip
        if settings.ephemeral_api or configured_api_url():
            with prefect_api(start_timeout_s=settings.prefect_start_s, on_server=note_server):
                return __getattr__("nightly_flow")(*args, **options)
        return night(*args, **options, prefect=False)
