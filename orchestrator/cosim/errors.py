"""The engine's error for input that cannot be used (a system, a setting, a value, an archive)."""


class ConfigError(ValueError):
    """A system description or experiment setting that cannot be used; the message names it."""
