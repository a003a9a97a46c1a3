"""The identifiers that name lake files and warehouse rows, and their one validator each.

Public API
----------
- :func:`session_id_of` : a recording's session id from its sha256 (its first 16 hex digits).
- :func:`validate_session_id` : 16 lowercase hex digits (the first 16 of the recording's sha256).
- :func:`is_session_id` : the same as a test, for filtering listings.
- :func:`is_patient_id` : a patient id as the inbox folder names it (1-64 of letters, digits,
  ``_`` and ``-``, starting with a letter or digit): :data:`PATIENT_ID`.
- :func:`validate_version` : a library version (or any id used as one path component):
  1-128 of ``[0-9A-Za-z_.+-]``, not starting with ``.`` (so never ``.`` or ``..``);
  :func:`is_version` the same as a test.
- :data:`SESSION_ID`, :data:`VERSION`, :data:`PATIENT_ID` : the patterns (match them with ``fullmatch``).

Both validators return the value unchanged and raise :class:`~pipeline.errors.ParameterError`
(a ``ValueError``) naming the value and the rule. pipeline.lake (file names) and
warehouse.loader (rows) use these and no other rule.
"""

from __future__ import annotations

import re

from pipeline.errors import ParameterError

__all__ = [
    "PATIENT_ID",
    "SESSION_ID",
    "VERSION",
    "is_patient_id",
    "is_session_id",
    "is_version",
    "session_id_of",
    "validate_session_id",
    "validate_version",
]

#: a session id: the first 16 lowercase hex digits of the recording's sha256
SESSION_ID = re.compile(r"[0-9a-f]{16}")
#: a library version: safe as one path component, never "." or ".."
VERSION = re.compile(r"[0-9A-Za-z_+-][0-9A-Za-z_.+-]{0,127}")
#: a patient id: the inbox folder's name, safe as a file name and in a page's address
PATIENT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def session_id_of(sha256: str) -> str:
    """The session id of a recording whose bytes hash to ``sha256`` (hex): its first 16 digits."""
    return sha256[:16]


def is_patient_id(value: object) -> bool:
    """True when ``value`` is a str matching :data:`PATIENT_ID`."""
    return isinstance(value, str) and PATIENT_ID.fullmatch(value) is not None


def is_session_id(value: object) -> bool:
    """True when ``value`` is a str of 16 lowercase hex digits."""
    return isinstance(value, str) and SESSION_ID.fullmatch(value) is not None


def validate_session_id(session_id: object) -> str:
    """Return ``session_id`` when it is 16 lowercase hex digits, else raise ``ParameterError``."""
    if not is_session_id(session_id):
        raise ParameterError(f"session_id={session_id!r}, must be 16 lowercase hex digits")
    return session_id


def is_version(value: object) -> bool:
    """True when ``value`` is a str :func:`validate_version` accepts."""
    return isinstance(value, str) and VERSION.fullmatch(value) is not None


def validate_version(version: object, *, name: str = "analysis_version") -> str:
    """Return ``version`` when it is safe as one path component, else raise ``ParameterError``
    (the message names it ``name``)."""
    if not is_version(version):
        raise ParameterError(
            f"{name}={version!r}, must be 1-128 of [0-9A-Za-z_.+-], not starting with '.'"
        )
    return version
