"""One documented error base for the control core, with subclasses that match builtins."""


class ExotutorError(Exception):
    """Base of every error the control core raises on purpose."""


class ConfigError(ExotutorError, ValueError):
    """A parameter or scenario value is outside what the product accepts.

    The message always names the field and the allowed values or range.
    """


class DataError(ExotutorError, ValueError):
    """A data file (gait reference, recorded trial) is missing, malformed or inconsistent."""
