"""The Prefect and Dask runtime of the nightly flow: the API the workers share, the task runner.

Public API
----------
- :func:`quiet_defaults` : Prefect's and Dask's quiet environment defaults (the environment
  wins when set); call it before prefect or distributed is imported.
- :func:`prefect_api` : a context manager that makes sure a Prefect API exists for the flow
  and its Dask workers (a temporary local one when ``PREFECT_API_URL`` is unset); yields its URL.
- :func:`task_runner` : the :class:`prefect_dask.DaskTaskRunner` of a night: a local cluster of
  single-threaded worker processes, or the scheduler at ``dask_address``.

prefect, prefect_dask and distributed are imported inside the functions, so importing this
module costs nothing.
"""

from __future__ import annotations

import contextlib
import os

__all__ = ["QUIET_ENV", "prefect_api", "quiet_defaults", "task_runner"]

#: environment defaults that keep the night quiet (set before prefect and distributed import)
QUIET_ENV = {
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DASK_LOGGING__DISTRIBUTED": "error",
    "DASK_DISTRIBUTED__WORKER__DAEMON": "false",
}

#: seconds the temporary Prefect API server may take to answer (Prefect's own default is 20 s,
#: which a fresh database's migrations on a loaded 2-core machine exceed); the environment's
#: PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS wins when set
_SERVER_START_S = 180


def quiet_defaults() -> None:
    """Set :data:`QUIET_ENV` where the environment does not set it already."""
    for key, value in QUIET_ENV.items():
        os.environ.setdefault(key, value)


def task_runner(workers: int, dask_address: str | None):
    """A DaskTaskRunner on the scheduler at ``dask_address``, else on a new LocalCluster of
    ``workers`` single-threaded processes."""
    from prefect_dask import DaskTaskRunner

    if dask_address:
        return DaskTaskRunner(address=dask_address)
    return DaskTaskRunner(
        cluster_kwargs={
            "n_workers": int(workers),
            "threads_per_worker": 1,
            "processes": True,
            "dashboard_address": ":0",  # a free port: never collides with another cluster
        }
    )


@contextlib.contextmanager
def prefect_api():
    """A Prefect API for the flow and its Dask workers; yields its URL.

    With ``PREFECT_API_URL`` set (a real server, e.g. ``scripts/prefect-server.sh``) that one
    is used. Otherwise one temporary local server is started for the whole run (Prefect's
    ephemeral mode, database under ``PREFECT_HOME``) and its URL is exported, so the worker
    processes report to it instead of each starting a server of their own.
    """
    from prefect.settings import PREFECT_API_URL, temporary_settings

    url = PREFECT_API_URL.value()
    prior = os.environ.get("PREFECT_API_URL")
    server = None
    if not url:
        from prefect.server.api.server import SubprocessASGIServer

        server = _start_local_server(SubprocessASGIServer)
        url = server.api_url
    os.environ["PREFECT_API_URL"] = url
    try:
        with temporary_settings(updates={PREFECT_API_URL: url}):
            yield url
            if server is not None:
                _drain_prefect_logs()
    finally:
        if prior is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = prior
        if server is not None:
            server.stop()


def _start_local_server(factory, attempts: int = 2):
    """Start a temporary Prefect API server, retrying once on a start-up timeout."""
    timeout = int(os.environ.get("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS") or _SERVER_START_S)
    for attempt in range(1, attempts + 1):
        server = factory()
        try:
            server.start(timeout=timeout)
            return server
        except RuntimeError as exc:
            server.stop()
            if attempt == attempts:
                raise RuntimeError(f"the temporary Prefect API server did not start in {timeout} s "
                                   f"({attempts} tries): {str(exc)[:300]}") from None
    raise AssertionError("unreachable")


def _drain_prefect_logs() -> None:
    """Send queued run logs and events before a temporary server stops."""
    try:
        from prefect.events.worker import EventsWorker
        from prefect.logging.handlers import APILogWorker

        APILogWorker.drain_all(timeout=5)
        EventsWorker.drain_all(timeout=5)
    except Exception:  # best effort on the way out (Prefect internals): the night is done
        pass
