"""The machinery every part of :mod:`pipeline.config` shares: validation on construction, the
dict (and TOML) round trip with named overrides, and the checks' one-line errors.

Public API
----------
- :class:`_Config` : the base of every frozen config part (``to_dict``, ``from_dict``,
  ``updated``; ``_check`` run on construction, through :func:`dataclasses.replace` too).
- :func:`_finite`, :func:`_integer`, :func:`_choice`, :func:`_share` : the checks, raising
  :class:`~pipeline.errors.ParameterError` that names the value and the rule.

The settings themselves, every number that changes a result, are :mod:`pipeline.config`'s.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace

from pipeline.errors import ParameterError

__all__ = ["_Config", "_choice", "_finite", "_integer", "_share"]


def _finite(name: str, value, *, lo=None, hi=None, lo_open=False, hi_open=False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value < hi if hi_open else value <= hi
    if not ok:
        lo_s = "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
        hi_s = "" if hi is None else f"{'<' if hi_open else '<='} {hi:g}"
        rng = " and ".join(s for s in (lo_s, hi_s) if s) or "finite"
        raise ParameterError(f"{name}={value!r}, must be a finite number {rng}")


def _integer(name: str, value, lo: int, hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        rng = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ParameterError(f"{name}={value!r}, must be an integer {rng}")


def _choice(name: str, value, options: frozenset) -> None:
    if value not in options:
        raise ParameterError(f"{name}={value!r}, must be one of {sorted(options)}")


def _share(name: str, value) -> None:
    _finite(name, value, lo=0.0, hi=1.0)


class _Config:
    """Validation on construction, dict round trip, digest: shared by every config part."""

    def __post_init__(self) -> None:
        self._check()

    def _check(self) -> None:  # pragma: no cover - each part overrides
        pass

    def validate(self):
        """Kept for callers of the first release: configs validate when made; returns self."""
        self._check()
        return self

    def to_dict(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, _Config):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, dict):
                v = {k: v[k] for k in sorted(v)}
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: dict, *, where: str = "config"):
        """A config from a mapping of overrides of the defaults (see :meth:`updated`)."""
        return cls().updated(data, where=where)

    def updated(self, data: dict, *, where: str = "config"):
        """A copy with the settings in ``data`` replaced; nested tables update nested parts.
        Unknown keys are errors that name them."""
        if not isinstance(data, dict):
            raise ParameterError(f"{where}: expected a table of settings, got {type(data).__name__}")
        known = {f.name for f in fields(self)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"{where}: unknown setting(s) {unknown}; known: {sorted(known)}")
        kw = {}
        for name, value in data.items():
            current = getattr(self, name)
            if isinstance(current, _Config):
                kw[name] = current.updated(value, where=f"{where}.{name}")
            elif value == "none":  # TOML has no null: "none" clears an optional setting
                kw[name] = None
            elif name == "joints" and isinstance(value, list):
                kw[name] = tuple(value)
            else:
                kw[name] = value
        return replace(self, **kw)
