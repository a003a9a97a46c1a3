"""Helpers shared by the analysis commands: reading a BVH argument with a one-line error."""

from __future__ import annotations

import sys

__all__ = ["read_or_exit", "fail"]


def fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 1


def read_or_exit(path: str):
    """Parse ``path`` or raise SystemExit(1) with the BvhError's file:line: problem."""
    from pipeline.bvh import read_bvh
    from pipeline.errors import BvhError

    try:
        return read_bvh(path)
    except BvhError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
