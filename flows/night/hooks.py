"""Test hooks of the night: what a test asks a night to do at a moment it cannot reach otherwise.

Public API
----------
- :class:`NightHooks` : passed to :func:`flows.night.night` (``hooks=``) and from there to every
  task as plain data (so it reaches ``dask worker`` processes on other machines too); ``vtrainer
  nightly --test-hooks JSON`` passes one from the command line. A night without hooks (every
  real one) never looks at them. Nothing here reads the environment.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["NightHooks"]


@dataclass(frozen=True)
class NightHooks:
    """What a test needs a night to do.

    Attributes
    ----------
    hang_after_results : str, optional
        a folder: the first analysis task to claim it (an exclusive ``claimed`` file there)
        writes ``<session_id>.done`` once its results are in the lake and then sleeps, so a test
        can kill the night, or that worker, mid-analysis. The other tasks go on.
    kill_worker_for : str, optional
        a session id whose analysis task kills its own worker process (as the out-of-memory
        killer would), so a test can check that a dead worker fails that session alone.
    """

    hang_after_results: str | None = None
    kill_worker_for: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict | None) -> NightHooks:
        return cls(**(data or {}))

    def before_analysis(self, session_id: str) -> None:
        """In an analysis task, after its session is read: die if asked to."""
        if self.kill_worker_for == session_id:
            os._exit(137)

    def after_results(self, session_id: str) -> None:
        """In an analysis task, once its results are in the lake: hang if this task claims the
        folder first."""
        if not self.hang_after_results:
            return
        folder = Path(self.hang_after_results)
        try:
            fd = os.open(folder / "claimed", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.close(fd)
        (folder / f"{session_id}.done").write_text(str(os.getpid()))
        time.sleep(600)
