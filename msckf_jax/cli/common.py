"""What every command shares: bad input as a one-line error and exit code 2."""

import sys

from msckf_jax.errors import ConfigError, InputError, NotInitializedError


def guarded(fn) -> int:
    """``fn()``'s exit code; a `ConfigError`, `InputError` or `NotInitializedError` printed as one
    line and 2, Ctrl-C as 130."""
    try:
        return fn()
    except (ConfigError, InputError, NotInitializedError) as err:
        print(f"msckf-jax: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("msckf-jax: interrupted; the trajectory so far is written", file=sys.stderr)
        return 130
