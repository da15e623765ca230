"""The one exception hierarchy of the project.

Everything the user can cause is raised as a subclass of :class:`CompanionError`, and the CLI turns it into
one line on stderr and exit status 2 (never a traceback)::

    CompanionError
     ├── InputError            bad user input: a file, a flag, a profile field (exit 2)
     │    ├── TracksFileError  a --tracks CSV that cannot be used (names file, line, field)
     │    ├── ProfileError     a mission profile that fails validation (names file, field, expectation)
     │    └── ParameterError   a bad CLI / model parameter (names the parameter)
     ├── SolverError           an ILP solver that is missing or failed
     ├── EndpointError         a MAVLink / MQTT endpoint that cannot be parsed or opened
     └── ProtocolError         a MAVLink packet that cannot be used (counted, never fatal in the service)

Library exceptions (pymavlink, PuLP, pydantic, OSError) are caught at the adapter that called the library and
re-raised as one of these with ``raise ... from exc``.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Base of every error this project raises on purpose."""

    exit_code = 2


class InputError(CompanionError):
    """Bad input from the user: a file, a command-line flag or a profile field."""


class TracksFileError(InputError):
    """A tracks CSV that cannot be used.

    The message always names the file, and where known the line (1-based, header = line 1) and the field.
    """

    def __init__(self, path: str, message: str, *, line: int | None = None, field: str | None = None):
        self.path = path
        self.message = message
        self.line = line
        self.field = field
        where = path if line is None else f"{path}:{line}"
        if field is not None:
            where += f": field '{field}'"
        super().__init__(f"{where}: {message}")

    def __reduce__(self) -> tuple[object, ...]:  # pickles (a worker process hands it back)
        return (_tracks_error, (type(self), self.path, self.message, self.line, self.field))


class ProfileError(InputError):
    """A mission profile that fails to load or validate (names the file and the field)."""


class ParameterError(InputError):
    """A bad parameter: ``ParameterError('r_cov_km', 'must be > 0, got -1')``."""

    def __init__(self, name: str, message: str):
        self.name = name
        self.message = message
        super().__init__(f"{name}: {message}")

    def __reduce__(self) -> tuple[object, ...]:  # pickles (a worker process hands it back)
        return (type(self), (self.name, self.message))


class SolverError(CompanionError):
    """An ILP solver that is not installed, or that failed without a usable answer."""


class EndpointError(CompanionError):
    """A MAVLink or MQTT endpoint that cannot be parsed or opened."""


class ProtocolError(CompanionError):
    """A MAVLink packet or field that cannot be used (bad CRC, out-of-range value, wrong target...)."""


def _tracks_error(cls: type[TracksFileError], path: str, message: str, line: int | None,
                  field: str | None) -> TracksFileError:
    return cls(path, message, line=line, field=field)
