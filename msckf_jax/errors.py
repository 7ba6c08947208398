"""The errors msckf_jax raises for bad input; each message names the file, topic or line."""


class InputError(ValueError):
    """Bad input data; the message names the file (and line) at fault."""


class ConfigError(ValueError):
    """A configuration file is malformed; the message names the file and the key."""


class NotInitializedError(ValueError):
    """The data offered cannot initialize the filter; the message says why."""


class NotStillError(NotInitializedError):
    """The interval offered for static initialization is not still."""
