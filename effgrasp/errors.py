"""The exception types that mean bad input (a file, a path, a value), not a bug in effgrasp.

A leaf module: it imports nothing of effgrasp, so every other module can import it. The entry points
(`effgrasp.config.run_entry_point`) turn any of `USER_ERRORS` into one line ``<command>: error: <message>``
and exit status 2.
"""

from __future__ import annotations


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or malformed; the message names the file and the problem."""


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: missing, not a checkpoint, or not an effgrasp one."""


class InputError(ValueError):
    """An input image (or camera setting) that cannot be used; the message names the file and what to do."""


class ExportError(RuntimeError):
    """The exported graph does not reproduce the eager network."""


class ConfigError(ValueError):
    """A config value of the wrong type or outside its range; the message names the key and the fix."""


class RunDirError(ValueError):
    """The run directory holds a run that a new run would overwrite."""


USER_ERRORS: tuple[type[BaseException], ...] = (
    DatasetError, CheckpointError, InputError, ExportError, ConfigError, RunDirError, FileNotFoundError,
)
