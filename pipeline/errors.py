"""Errors a user can act on.

Every problem with the user's input (frames, config, an existing output) is raised as an
:class:`InputError`; a model, solver or fit input outside its domain is raised by the physics as a
:class:`closures.exceptions.ClosureError`.  The CLI prints the one-line message of any of
:data:`USER_ERRORS` and exits with status 2, without a traceback.  Anything else is a bug and keeps
its traceback.
"""
from closures.exceptions import ClosureError


class InputError(Exception):
    """Bad input: a missing or corrupt frame, a bad config value, an output that already exists.

    The message is one line and names the offending file or key.
    """


class StorageError(InputError):
    """An output could not be written because of its storage: full, read-only, not permitted.

    ``errno`` is the operating system's error number, so that a caller can tell a fault that every
    other output would share (a full disk stops a whole batch) from one of this output alone.
    """

    def __init__(self, message: str, errno: int):
        super().__init__(message)
        self.errno = errno


class ConfigError(InputError):
    """A scene, solver or campaign config is wrong; the message names the key."""


USER_ERRORS = (InputError, ClosureError)
"""The errors the CLI prints as one line with exit status 2."""
