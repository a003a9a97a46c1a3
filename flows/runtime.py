"""The Prefect and Dask runtime of the nightly flow: the API the workers share, the task runners.

Public API
----------
- :func:`quiet_defaults` : Prefect's and Dask's quiet environment defaults (the environment
  wins when set); call it before prefect or distributed is imported.
- :func:`prefect_home_default` : put Prefect's home (settings, database) under the data folder
  unless ``PREFECT_HOME`` is set; call it before prefect is imported.
- :func:`prefect_api` : a context manager that makes sure a Prefect API exists for the flow
  and its Dask workers (``PREFECT_API_URL``, checked to answer, or a temporary local server);
  yields its URL.
- :func:`check_prefect_api` : the one-line problem with ``PREFECT_API_URL``, or None.
- :func:`configured_api_url` : the Prefect API the environment or Prefect's settings files name,
  if any (prefect imported only when a settings file could name one).
- :func:`flush_worker_prefect` : after a Prefect night, every worker sends its events and run
  logs to tonight's API and drops those services.
- :func:`task_runner` : the :class:`prefect_dask.DaskTaskRunner` of a night run as a Prefect
  flow: a local cluster of single-threaded worker processes, or the scheduler at
  ``dask_address``.
- :class:`DaskRunner` : the same cluster without Prefect, for a local night with no API
  (``vtrainer nightly`` by default): tasks' plain functions on Dask.
- :func:`connect_dask` : a client on ``dask_address``, or a one-line :class:`RuntimeSetupError`.
- :func:`time_limit` : a time budget for the code of one task (:class:`TimeLimitExceeded`).
- :class:`RuntimeSetupError` : the API or the cluster cannot be reached (one line).
- :func:`step` : a decorator that makes a function one of the flow's steps: the plain function
  as ``.fn`` (what a night without Prefect runs), the Prefect task as ``.task``, made on first
  use (importing prefect costs 3-4 s of CPU a process: the night's and each worker's).

Why a night can run without Prefect: Prefect 3 cannot run a flow without an API (with
``PREFECT_API_URL`` unset and ephemeral mode off, the first task raises "No Prefect API URL
provided"); its ephemeral mode starts a uvicorn server subprocess that must answer within
``PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS`` (20 s by default), measured at 23 s (an
existing database) to 50 s (a new one, migrations) on a loaded 2-core machine, plus 14 s to
import prefect, and it outlives a ``kill -9`` of its night. The steps of the flow are plain
functions, so a local night runs them on the same Dask cluster directly; with
``PREFECT_API_URL`` (or ``VTRAINER_EPHEMERAL_API=true``) the same steps run as the Prefect flow.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

from pipeline.errors import PipelineError

__all__ = [
    "QUIET_ENV",
    "DaskRunner",
    "RuntimeSetupError",
    "TimeLimitExceeded",
    "check_prefect_api",
    "configured_api_url",
    "connect_dask",
    "flush_worker_prefect",
    "process_alive",
    "prefect_api",
    "prefect_home_default",
    "quiet_defaults",
    "step",
    "task_runner",
    "time_limit",
    "watch",
]

#: environment defaults that keep the night quiet (set before prefect and distributed import).
#: ``allowed-failures 0``: a task whose worker dies (out of memory, a hard time limit) fails at
#: once instead of being retried on three more workers and killing each of them.
#: The last three keep Dask's own bookkeeping out of the night's CPU (measured on a 25-session
#: night: 27 of 111 CPU-s outside the tasks, 15 of 96 with them): the workers' statistical
#: profiler samples every thread 100 times a second for a dashboard nobody reads; the event-loop
#: tick (a blocked-loop warning) runs every 20 ms and the system monitor every 0.5 s in the
#: scheduler, the nannies and each worker.
QUIET_ENV = {
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DASK_LOGGING__DISTRIBUTED": "error",
    "DASK_DISTRIBUTED__WORKER__DAEMON": "false",
    "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0",
    "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False",
    "DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL": "1s",
    "DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL": "5s",
}


class RuntimeSetupError(PipelineError):
    """The Prefect API or the Dask scheduler a night needs cannot be reached (one line)."""


class TimeLimitExceeded(Exception):
    """Raised inside code that ran past its :func:`time_limit`. Not a ``TimeoutError``: that is
    an ``OSError``, which the night reads as "the lake could not be read, try again tomorrow";
    a session over its budget is the session's own failure, recorded once."""


def quiet_defaults() -> None:
    """Set :data:`QUIET_ENV` where the environment does not set it already."""
    for key, value in QUIET_ENV.items():
        os.environ.setdefault(key, value)


def prefect_home_default(home, *, dir_mode: int = 0o770) -> None:
    """``PREFECT_HOME`` := ``home`` (absolute, created) unless the environment sets it:
    Prefect's profile and database stay beside the clinic's data instead of ``~/.prefect``."""
    from pathlib import Path

    if "PREFECT_HOME" in os.environ:
        return
    from pipeline.files import make_dirs

    home = Path(home).resolve()
    try:
        make_dirs(home, dir_mode)
    except OSError:
        return  # an unwritable place: the checks before the night say so in one line
    os.environ["PREFECT_HOME"] = str(home)


# ------------------------------------------------------------------------------ Dask


def connect_dask(address: str, *, timeout_s: float = 20.0):
    """A :class:`distributed.Client` on the scheduler at ``address``; :class:`RuntimeSetupError`
    (one line) when none answers within ``timeout_s``."""
    from distributed import Client

    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise RuntimeSetupError(f"no Dask scheduler answers at --dask-address {address} within {timeout_s:g} s "
                                f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]})") from None  # fmt: skip


#: one thread per worker process for every native pool (numba's, BLAS's, OpenMP's): the local
#: cluster runs one single-threaded worker per core, and pools sized to every core oversubscribe
#: the machine (idle BLAS threads spin on the cores the other workers need).
WORKER_THREAD_ENV = {name: "1" for name in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                            "MKL_NUM_THREADS")}  # fmt: skip


def _cluster_kwargs(workers: int) -> dict:
    return {
        "n_workers": int(workers),
        "threads_per_worker": 1,
        "processes": True,
        "dashboard_address": ":0",  # a free port: never collides with another cluster
        "env": dict(WORKER_THREAD_ENV),
    }


class Step:
    """One step of the flow: ``fn`` the plain function, ``task`` its Prefect task (made, and
    prefect imported, on first use); calling the step calls the task. See :func:`step`."""

    def __init__(self, fn, options: dict):
        self.fn = fn
        self._options = options
        self._task = None
        self.__name__ = fn.__name__
        self.__qualname__ = fn.__qualname__
        self.__doc__ = fn.__doc__
        self.__wrapped__ = fn

    @property
    def task(self):
        if self._task is None:
            from prefect import task
            from prefect.cache_policies import NO_CACHE

            self._task = task(**{"cache_policy": NO_CACHE, **self._options})(self.fn)
        return self._task

    def __call__(self, *args, **kwargs):
        return self.task(*args, **kwargs)

    def __repr__(self) -> str:
        return f"Step({self.fn.__module__}.{self.fn.__qualname__})"


def step(**options):
    """``@step(name=..., retries=0)``: the function as a :class:`Step` of the flow, its Prefect
    task made with ``options`` only when a Prefect night asks for it. ``cache_policy`` is
    Prefect's NO_CACHE unless given (every step writes files: its result is never reused)."""

    def wrap(fn) -> Step:
        return Step(fn, options)

    return wrap


def task_runner(workers: int, dask_address: str | None, *, connect_timeout_s: float = 20.0):
    """A DaskTaskRunner on the scheduler at ``dask_address`` (checked to answer first), else
    on a new LocalCluster of ``workers`` single-threaded processes; ``.as_completed`` is
    Prefect's."""
    from prefect.futures import as_completed
    from prefect_dask import DaskTaskRunner

    if dask_address:
        connect_dask(dask_address, timeout_s=connect_timeout_s).close()
        runner = DaskTaskRunner(address=dask_address)
    else:
        runner = DaskTaskRunner(cluster_kwargs=_cluster_kwargs(workers))
    runner.as_completed = as_completed
    submit = runner.submit
    runner.submit = lambda task, parameters, **kw: submit(getattr(task, "task", task), parameters, **kw)
    return runner


class DaskRunner:
    """The night's Dask cluster without Prefect: ``submit(task, parameters)`` runs the task's
    plain function (``task.fn``) on a worker and returns a :class:`distributed.Future`.

    The same cluster as :func:`task_runner` (a LocalCluster of ``workers`` single-threaded
    processes, started when first needed, or the scheduler at ``dask_address``, connected to at
    once), the same submit / as_completed / ``client`` interface the flow's steps use."""

    def __init__(self, workers: int, dask_address: str | None, *, connect_timeout_s: float = 20.0):
        self.workers, self.address, self.timeout = int(workers), dask_address, connect_timeout_s
        self._client = None
        self._cluster = None

    def __enter__(self) -> DaskRunner:
        if self.address:  # asked at once: a scheduler that does not answer stops the night early
            self._client = connect_dask(self.address, timeout_s=self.timeout)
        return self

    @property
    def started(self) -> bool:
        """Whether a client exists (the local cluster starts on first use of :attr:`client`)."""
        return self._client is not None

    @property
    def client(self):
        """The :class:`distributed.Client`; the local cluster is started on first use, so a
        night with nothing to ingest or analyse never starts one (2-3 s of its fixed cost)."""
        if self._client is None:
            from distributed import Client, LocalCluster

            self._cluster = LocalCluster(**_cluster_kwargs(self.workers))
            self._client = Client(self._cluster)
        return self._client

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()

    def submit(self, task, parameters: dict):
        return self.client.submit(getattr(task, "fn", task), **parameters, pure=False)

    @staticmethod
    def as_completed(futures):
        if not futures:  # nothing submitted: no client to ask (the cluster may never start)
            return iter(())
        from distributed import as_completed

        return as_completed(futures)


# ------------------------------------------------------------------------------ time limit


@contextlib.contextmanager
def time_limit(seconds: float | None, *, hard_exit_after_s: float | None = None):
    """Run the block under a time budget: past ``seconds``, :class:`TimeLimitExceeded` is
    raised in this thread (at its next Python instruction: compiled kernels finish their call
    first). When ``hard_exit_after_s`` is given and the block has still not ended that much
    later (stuck in one compiled call), the process exits with status 70: meant for a Dask
    worker of the night's own cluster, whose nanny starts a fresh one while the scheduler
    fails the task."""
    if not seconds:
        yield
        return
    import ctypes

    target = threading.get_ident()
    done = threading.Event()
    lock = threading.Lock()

    def watch() -> None:
        if done.wait(seconds):
            return
        with lock:
            if done.is_set():
                return
            ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(target), ctypes.py_object(TimeLimitExceeded))
        if hard_exit_after_s is not None and not done.wait(hard_exit_after_s):
            os._exit(70)

    watcher = threading.Thread(target=watch, name="vtrainer-time-limit", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        with lock:
            done.set()


# ------------------------------------------------------------------------------ Prefect API


def check_prefect_api(url: str, *, timeout_s: float = 10.0) -> str | None:
    """None when the Prefect API at ``url`` answers its health check, else the problem in one
    line (how to start a server included)."""
    import httpx

    try:
        r = httpx.get(url.rstrip("/") + "/health", timeout=timeout_s)
        if r.status_code == 200:
            return None
        problem = f"answered HTTP {r.status_code}"
    except httpx.HTTPError as exc:
        problem = f"{type(exc).__name__}: {' '.join(str(exc).split())[:160]}"
    return (f"no Prefect API answers at PREFECT_API_URL={url} ({problem}); start one with "
            "scripts/prefect-server.sh, or unset PREFECT_API_URL to run the night without one")  # fmt: skip


def configured_api_url() -> str | None:
    """The Prefect API a night should use: ``PREFECT_API_URL`` from the environment, else from
    the active Prefect profile (``prefect config set``) or a settings file, else None.

    Prefect is imported to ask only when one of the places it reads settings from could hold
    one (:func:`_settings_may_name_an_api`): importing it costs 3-4 s. A program that imported
    prefect already (and may have set an API in its settings context, as
    ``prefect_test_harness`` does) is asked directly."""
    if os.environ.get("PREFECT_API_URL"):
        return os.environ["PREFECT_API_URL"]
    if "prefect.settings" not in sys.modules and not _settings_may_name_an_api():
        return None
    from prefect.settings import PREFECT_API_URL

    return PREFECT_API_URL.value() or None


def _settings_may_name_an_api(cwd=None) -> bool:
    """False only when none of Prefect 3's settings files can name an API: the profiles file
    (``$PREFECT_PROFILES_PATH``, else ``$PREFECT_HOME/profiles.toml``, else
    ``~/.prefect/profiles.toml``) and ``.env`` do not mention ``PREFECT_API_URL``, and the
    working folder has no ``prefect.toml`` and no ``[tool.prefect]`` in ``pyproject.toml``."""
    from pathlib import Path

    cwd = Path.cwd() if cwd is None else Path(cwd)
    home = Path(os.environ.get("PREFECT_HOME") or Path.home() / ".prefect").expanduser()
    profiles = Path(os.environ.get("PREFECT_PROFILES_PATH") or home / "profiles.toml").expanduser()

    def mentions(path: Path, text: str) -> bool:
        try:
            return text in path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return False

    return (mentions(profiles, "PREFECT_API_URL") or mentions(cwd / ".env", "PREFECT_API_URL")
            or (cwd / "prefect.toml").exists() or mentions(cwd / "pyproject.toml", "tool.prefect"))  # fmt: skip


async def _flush_prefect_services() -> bool:
    """On a worker: send its queued Prefect events and run logs, then stop those services (the
    next task starts new ones); False when the worker never ran a Prefect task."""
    if "prefect.events.worker" not in sys.modules:
        return False
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    await APILogWorker.drain_all(timeout=10, at_exit=False)
    await EventsWorker.drain_all(timeout=10, at_exit=False)
    return True


def flush_worker_prefect(runner, say=print) -> None:
    """After a Prefect night's tasks: every worker sends what it holds to tonight's API and
    drops its events and log services. Prefect keeps one of each per process, bound to the API
    of the night that first used it; long-lived workers (``--dask-address``) sent every later
    night's task runs to the first night's (temporary) API, and they were lost."""
    try:
        runner.client.run(_flush_prefect_services)
    except Exception as exc:  # best effort (Prefect internals, a worker gone): results are written
        say(f"nightly: the workers' Prefect events were not flushed ({type(exc).__name__}: {exc})")


@contextlib.contextmanager
def prefect_api(*, start_timeout_s: int = 180, on_server=None):
    """A Prefect API for the flow and its Dask workers; yields its URL.

    With ``PREFECT_API_URL`` set (a real server, e.g. ``scripts/prefect-server.sh``) that one
    is used, once it answers (:class:`RuntimeSetupError` otherwise). Otherwise one temporary
    local server is started for the whole run (Prefect's ephemeral mode, database under
    ``PREFECT_HOME``), given ``start_timeout_s`` to answer and tried twice, and its URL is
    exported, so the worker processes report to it instead of each starting a server of their
    own. A watcher process stops that server if this process dies without stopping it
    (``kill -9``); ``on_server(pid)`` is told its pid (the night lock records it).
    """
    from prefect.settings import PREFECT_API_URL, temporary_settings

    url = configured_api_url()
    prior = os.environ.get("PREFECT_API_URL")
    server = None
    if url:
        problem = check_prefect_api(url)
        if problem:
            raise RuntimeSetupError(problem)
    else:
        from prefect.server.api.server import SubprocessASGIServer

        server = _start_local_server(SubprocessASGIServer, timeout=start_timeout_s)
        url = server.api_url
        pid = server.server_process.pid
        _watch_orphan(os.getpid(), pid)
        if on_server is not None:
            on_server(pid)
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


def _start_local_server(factory, attempts: int = 2, *, timeout: int | None = None):
    """Start a temporary Prefect API server, retrying once on a start-up timeout. The
    environment's PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS wins over ``timeout``."""
    timeout = int(os.environ.get("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS") or timeout or 180)
    for attempt in range(1, attempts + 1):
        server = factory()
        try:
            server.start(timeout=timeout)
            return server
        except RuntimeError as exc:
            server.stop()
            if attempt == attempts:
                raise RuntimeSetupError(f"the temporary Prefect API server did not start in {timeout} s "
                                        f"({attempts} tries): {' '.join(str(exc).split())[:300]}") from None  # fmt: skip
    raise AssertionError("unreachable")


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (a killed night its parent has not
    reaped yet counts as gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # someone else's: it exists
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True  # no /proc (not Linux): kill(0) said it exists


def _watch_orphan(parent: int, child: int) -> None:
    """Start a small detached process (``python -m flows.runtime --watch``) that stops
    ``child`` once ``parent`` is gone."""
    import subprocess

    subprocess.Popen([sys.executable, "-m", "flows.runtime", "--watch", str(parent), str(child)],
                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                     start_new_session=True, close_fds=True)  # fmt: skip


def watch(parent: int, child: int, *, every_s: float = 1.0) -> None:
    """Poll every ``every_s``: when ``parent`` is gone, SIGTERM ``child`` and SIGKILL it 10 s
    later; return as soon as ``child`` is gone."""
    import signal

    while process_alive(child):
        if not process_alive(parent):
            try:
                os.kill(child, signal.SIGTERM)
                deadline = time.monotonic() + 10
                while process_alive(child) and time.monotonic() < deadline:
                    time.sleep(0.1)
                if process_alive(child):
                    os.kill(child, signal.SIGKILL)
            except ProcessLookupError:
                pass
            return
        time.sleep(every_s)


def stop_stale_server(pid: int | None) -> bool:
    """SIGTERM ``pid`` when it is still a temporary Prefect API server (its command line runs
    ``prefect.server.api.server:create_app``): one a killed night left running. Returns
    whether it did."""
    import signal

    if not pid:
        return False
    try:
        with open(f"/proc/{int(pid)}/cmdline", "rb") as f:
            cmd = f.read()
    except OSError:
        return False
    if b"prefect.server.api.server:create_app" not in cmd:
        return False
    try:
        os.kill(int(pid), signal.SIGTERM)
    except ProcessLookupError:
        return False
    deadline = time.monotonic() + 10
    while process_alive(int(pid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return True


def _drain_prefect_logs() -> None:
    """Send queued run logs and events before a temporary server stops."""
    try:
        from prefect.events.worker import EventsWorker
        from prefect.logging.handlers import APILogWorker

        APILogWorker.drain_all(timeout=5)
        EventsWorker.drain_all(timeout=5)
    except Exception:  # best effort on the way out (Prefect internals): the night is done
        pass


if __name__ == "__main__" and sys.argv[1:2] == ["--watch"]:  # the server watcher (_watch_orphan)
    watch(int(sys.argv[2]), int(sys.argv[3]))
