"""Helpers shared by the analysis commands: reading a BVH argument with a one-line error."""

from __future__ import annotations

import sys

from pipeline.errors import PipelineError

__all__ = ["read_recording", "fail", "CommandError", "add_warehouse_argument"]


class CommandError(PipelineError):
    """A user-facing error: ``vtrainer`` prints ``error: <message>`` and exits with status 1
    (as for every :class:`pipeline.errors.PipelineError`)."""


def fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 1


def read_recording(path: str):
    """Parse ``path`` or raise :class:`CommandError` with the BvhError's file:line: problem;
    a frame rate outside the settings' range (``Frame Time: 1e300``) is refused the same way."""
    from flows.settings import get_settings
    from pipeline.bvh import read_bvh
    from pipeline.errors import BvhError
    from pipeline.motion import check_frame_rate

    settings = get_settings()
    try:
        return check_frame_rate(read_bvh(path, max_bytes=settings.max_bytes), fps_range=settings.fps_range)
    except BvhError as exc:
        raise CommandError(str(exc)) from None


def add_warehouse_argument(parser) -> None:
    """The ``--warehouse W`` option every warehouse command shares (resolved by flows.settings)."""
    from pathlib import Path

    parser.add_argument(
        "--warehouse",
        metavar="W",
        type=Path,
        default=None,
        help="DuckDB file (default: $VTRAINER_WAREHOUSE, else $VTRAINER_DATA_DIR/clinic.duckdb, else ./data/clinic.duckdb)",
    )
