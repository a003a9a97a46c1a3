"""Exceptions raised by the pipeline.

One small hierarchy, so callers can catch everything the pipeline raises on bad
input with ``PipelineError`` and still tell the kinds apart:

- :class:`PipelineError`: base class.
- :class:`BvhError`: a BVH file that cannot be read; names the file, the line and the problem.
- :class:`ParameterError`: a bad argument; names the value and what was expected.
- :class:`LibraryError`: a template library that cannot be used (folder, template, sidecar).
- :class:`InputFileError`: an input file that cannot be read as one: not a regular file (a FIFO,
  a device, a folder), larger than the size limit while it is read, or unreadable.

The other packages' errors derive from it too, so ``except PipelineError`` (what ``vtrainer``
turns into ``error: <message>``, exit status 1) catches every error of the project's own. All
of them, by where they are raised:

==============================================  ===============================================
``pipeline.errors.PipelineError``               the base class
``pipeline.errors.ParameterError``              a bad argument (also a ``ValueError``)
``pipeline.errors.BvhError``                    a malformed BVH file (also a ``ValueError``)
``pipeline.errors.LibraryError``                a template library that cannot be used
``pipeline.errors.InputFileError``              an input that cannot be read as a regular file
``warehouse.connection.WarehouseError``         the warehouse cannot be opened or written
``warehouse.connection.SchemaMismatchError``    a warehouse that disagrees with its schema
``warehouse.loader.LoadError``                  a lake the warehouse cannot load (nothing changed)
``warehouse.query.WarehouseNotFoundError``      no warehouse file (also a ``FileNotFoundError``)
``warehouse.query.ReadOnlyError``               a query that would change the warehouse
``warehouse.query.QueryError``                  a query DuckDB rejects
``flows.inbox.InboxError``                      an inbox path or sidecar outside the layout
``flows.settings.SettingsError``                a ``VTRAINER_*`` setting out of range
``flows.state.UnreadableFileError``             a lake record that exists but cannot be read
``flows.lock.NightLockedError``                 another night holds the lake or warehouse
``flows.runtime.RuntimeSetupError``             the Prefect API or Dask cluster is unreachable
``flows.night.NightError``                      the night cannot go on (its ``fatal`` line)
``flows.site.SiteError``                        the clinic site's folder cannot be written
``flows.commands._common.CommandError``         a command line that cannot be run
==============================================  ===============================================

A test holds this list to the project's classes (``tests/unit/test_house_rules.py``).
"""

from __future__ import annotations

__all__ = ["PipelineError", "BvhError", "ParameterError", "LibraryError", "InputFileError"]


class PipelineError(Exception):
    """Base class of every error the pipeline raises on bad input."""


class ParameterError(PipelineError, ValueError):
    """A parameter is out of range or of the wrong shape."""


class BvhError(PipelineError, ValueError):
    """A BVH file is malformed.

    Parameters
    ----------
    path : str
        The file (or a label for in-memory input).
    line : int or None
        1-based line number where the problem was found, ``None`` for whole-file problems.
    message : str
        What is wrong, with the offending value and what was expected.
    """

    def __init__(self, path: str, line: int | None, message: str) -> None:
        self.path = str(path)
        self.line = line
        self.message = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class LibraryError(PipelineError):
    """A template library cannot be used: a missing or empty folder, a bad template or sidecar,
    templates of different skeleton families. Names the file and the problem."""


class InputFileError(PipelineError):
    """An input file cannot be read as a file: not a regular file (a FIFO, a device, a socket, a
    folder), over the size limit (counted while reading, never trusted from ``stat``), or
    unreadable. Names the file and the problem."""
