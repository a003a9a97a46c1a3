"""What one night did: its summary, its verdict and its timing.

Public API
----------
- :class:`NightlySummary` : what one night did (printed at the end, returned by the flow).
- :func:`summary_ok`, :func:`every_input_failed` : the night's verdict (the exit status).
- :class:`NightError` : the night cannot go on (the summary's ``fatal`` line).
- :func:`say` : one progress line on stdout.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

from pipeline.errors import PipelineError

__all__ = ["NightError", "NightlySummary", "every_input_failed", "say", "summary_ok"]


def say(text: str) -> None:
    """One progress line of the night, on stdout, flushed."""
    print(text, flush=True)


class NightError(PipelineError):
    """The night cannot go on (the lake cannot be written, the warehouse stayed busy, the
    cluster cannot be reached): the summary's ``fatal`` line, ``vtrainer nightly`` exit 1."""


# ---------------------------------------------------------------------------- summary


@dataclass
class NightlySummary:
    """What one night did. Times are wall-clock seconds in the flow process, except
    ``task_seconds`` (summed over the workers' tasks: where the time goes; ``ingest_cpu`` and
    ``analysis_cpu`` are the tasks' own CPU seconds, the rest wall seconds).
    ``inbox_hashing`` counts the inbox files read to hash them (``hashed``) and those whose
    hash came from the inbox index unchanged (``from_index``).

    ``analysis_failed`` counts tonight's failed analyses; ``analysis_errors_new`` those of
    them recorded in ``analysis_errors`` (retried only by a new analysis version or a larger
    budget), ``analysis_errors_known`` the sessions not tried again because their failure at
    this version is recorded. A night is ``ok`` when the library loaded, nothing stopped it
    (``fatal``) and every failure is recorded: a failure that is not (the lake could not be
    read) is tried again next night and makes the exit status 1."""

    files_seen: int = 0
    ingested_new: int = 0
    already_known: int = 0
    failed: int = 0
    failed_new: int = 0
    sessions_moved: int = 0
    errors_cleared: int = 0
    library_version: str | None = None
    analysis_version: str | None = None
    config_digest: str | None = None
    library_error: str | None = None
    analysed: int = 0
    analysis_failed: int = 0
    analysis_errors_new: int = 0
    analysis_errors_known: int = 0
    backlog_analysed: int = 0
    backlog_waiting: int = 0
    recognised: dict[str, int] = field(default_factory=dict)
    not_recognised: int = 0
    loaded_sessions: int = 0
    ingest_errors_in_warehouse: int | None = None
    analysis_errors_in_warehouse: int | None = None
    memory_budget_mb: int | None = None
    time_budget_s: float | None = None
    fatal: str | None = None
    prefect: bool = False
    seconds: float = 0.0
    stage_seconds: dict[str, float] = field(default_factory=dict)
    task_seconds: dict[str, float] = field(default_factory=dict)
    n_workers: int = 0
    inbox_hashing: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    analysed_sessions: list[dict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return summary_ok(asdict(self))

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time a step of the night: its wall seconds are added to ``stage_seconds[name]``
        (a step that runs twice, the load before and after the backlog, adds up)."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.stage_seconds[name] = self.stage_seconds.get(name, 0.0) + time.perf_counter() - t0

    def to_json(self) -> dict:
        return asdict(self)

    def format(self) -> str:
        rec = ", ".join(f"{k} {v}" for k, v in sorted(self.recognised.items())) or "none"
        failed = ""
        if self.analysis_failed:
            failed = f" ({self.analysis_failed} failed, {self.analysis_errors_new} recorded in analysis_errors)"
        lines = [
            "nightly summary",
            f"  files seen        {self.files_seen}",
            f"  ingested new      {self.ingested_new}",
            f"  already known     {self.already_known}" + (f" ({self.sessions_moved} moved or new metadata)" if self.sessions_moved else ""),
            f"  failed            {self.failed} ({self.failed_new} new tonight)"
            + (f", {self.errors_cleared} old error(s) cleared" if self.errors_cleared else ""),
            f"  library version   {self.library_version or 'NONE: ' + str(self.library_error)}",
            f"  analysis version  {self.analysis_version or '-'}",
            f"  analysed          {self.analysed}{failed}",
            f"  analysis errors   {self.analysis_errors_known} known, not tried again",
            f"  backlog           {self.backlog_analysed} re-analysed with this version, {self.backlog_waiting} wait for the next nights",
            f"  recognised        {sum(self.recognised.values())}: {rec}",
            f"  not recognised    {self.not_recognised}",
            f"  warehouse loaded  {self.loaded_sessions} sessions",
            f"  time taken        {self.seconds:.1f} s on {self.n_workers} worker(s) ("
            + ", ".join(f"{k} {v:.1f} s" for k, v in self.stage_seconds.items())
            + ")",
        ]
        if self.fatal:
            lines.insert(1, f"  STOPPED           {self.fatal}")
        elif (reason := every_input_failed(asdict(self))) is not None:
            lines.insert(1, f"  FAILED            {reason}")
        for p in self.problems[:20]:
            lines.append(f"  ! {p}")
        if len(self.problems) > 20:
            lines.append(f"  ! ... and {len(self.problems) - 20} more (see ingest_errors and analysis_errors)")
        return "\n".join(lines)


def summary_ok(summary: dict) -> bool:
    """Whether a night's summary (as the flow returns it) is a success: the library loaded,
    nothing stopped the night, every failed analysis is recorded, and not every input failed
    (:func:`every_input_failed`)."""
    return (
        summary.get("library_error") is None
        and summary.get("fatal") is None
        and summary.get("analysis_failed", 0) == summary.get("analysis_errors_new", 0)
        and every_input_failed(summary) is None
    )


def every_input_failed(summary: dict) -> str | None:
    """One line when the night had input and all of it failed, else None: every inbox file an
    ingest error (at least one file), or every analysis tried tonight failed (at least one).
    Recorded or not, such a night did nothing useful and exits non-zero, so the scheduler's
    alert fires (a relative inbox on another machine, a budget below every session)."""
    seen = summary.get("files_seen", 0)
    if seen and not summary.get("ingested_new", 0) and not summary.get("already_known", 0):
        return f"every input failed: all {seen} inbox file(s) are ingest errors (see ingest_errors)"
    analysed, failed = summary.get("analysed", 0), summary.get("analysis_failed", 0)
    if failed and not analysed:
        return f"every input failed: all {failed} analysis(es) tried tonight failed (see analysis_errors)"
    return None
