"""The suite's two errors: bad input (the user's to fix) and faults at run time (not the input's).

Both subclass built-ins, as python-control's do, so a caller may catch ValueError or RuntimeError.
The command line reports either in one line: exit status 2 for a ConfigError, 1 for a RunError
(like a run that failed).
"""

from __future__ import annotations


class ConfigError(ValueError):
    """Input that cannot be used: a system description, a setting, a value, an archive; the
    message names it (file, key, component, variable).

    A refused setting's value carries its `setting` apart from the `refusal`, so that whoever knows
    where the value came from can name its source instead: the key in a file
    (`t.toml: tune.population = 0 must be ...`) or the flag it was given with (`--wolves 0 must be ...`).
    """

    def __init__(self, message: str, setting: str | None = None, file: object = None):
        self.refusal, self.setting, self.file = message, setting, file
        super().__init__(_named(message, setting, file))

    def __reduce__(self):  # pickled across processes with its parts
        return (ConfigError, (self.refusal, self.setting, self.file))

    def given_as(self, flag: str) -> ConfigError:
        """The same refusal of a value given on the command line with `flag` (no file, no key)."""
        return ConfigError(self.refusal, flag)

    def in_file(self, file: object) -> ConfigError:
        """The same refusal of a value read from `file` (a refusal already naming a file, such
        as a tune.json the settings point to, is kept whole after it)."""
        if self.file is not None:
            return ConfigError(f"{file}: {self}")
        return ConfigError(self.refusal, self.setting, file)


def _named(message: str, setting: str | None, file: object) -> str:
    """`tune.population = 0 must ...` for a key, `--wolves 0 must ...` for a flag,
    `experiment: the horizon ...` for a table; after `file: ` when it came from a file."""
    if setting is None:
        text = message
    elif setting.startswith("--"):
        text = f"{setting} {message}"
    elif "." in setting or "[" in setting:
        text = f"{setting} = {message}"
    else:
        text = f"{setting}: {message}"
    return text if file is None else f"{file}: {text}"


class RunError(RuntimeError):
    """A fault that is not the input's: a cluster that cannot be reached or has lost its
    workers, a host without a shared libpython, an export that fails its own validation."""
