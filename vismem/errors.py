"""Typed errors. The CLI maps them to exit codes; the library never exits.

- :class:`BadInput` (exit 2): the user's input is wrong (usage, config, files,
  artefacts). Its message is one paragraph naming the file or key and what was
  expected.
- :class:`TaskFailed` (exit 1): the input was fine but the task itself failed
  (no image path, servo did not converge).
"""

from __future__ import annotations


class VismemError(Exception):
    """Base of every error vismem raises on purpose."""

    exit_code = 2


class BadInput(VismemError):
    """Bad input: usage, config, files or artefacts. Exit code 2."""

    exit_code = 2


class ConfigError(BadInput):
    """A config value is unknown, of the wrong type or out of range."""


class ArtefactError(BadInput):
    """An artefact is missing, of the wrong schema or version, or unreadable."""


class StaleArtefact(ArtefactError):
    """An artefact was made from inputs that have changed since (an input hash differs)."""


class TaskFailed(VismemError):
    """The task itself failed (no path found, servo did not converge). Exit code 1."""

    exit_code = 1

    def __init__(self, message: str, summary: dict | None = None):
        super().__init__(message)
        #: machine-readable summary still printed under ``--json``
        self.summary = summary or {}
