"""`ConfigError` and the one-line exit every entry point gives for a user's mistake."""

from __future__ import annotations

import sys

EXIT_CONFIG_ERROR = 2


class ConfigError(ValueError):
    """A config value outside what is allowed; ``str()`` is the one-line message."""


def exit_on_config_error(fn, *args, **kwargs):
    """Run ``fn``; a `ConfigError` becomes its one-line message on stderr and exit status 2."""
    try:
        return fn(*args, **kwargs)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_CONFIG_ERROR)
