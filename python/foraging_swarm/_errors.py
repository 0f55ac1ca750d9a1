"""The package's exceptions."""


class ConfigError(ValueError):
    """A configuration broke a rule: the same error as the command line's
    ``file: `key`: rule`` (``file``, ``key`` and ``rule`` are attributes)."""

    def __init__(self, file, key, rule):
        super().__init__(f"{file}: `{key}`: {rule}")
        self.file = file
        self.key = key
        self.rule = rule


class SwarmError(RuntimeError):
    """A run could not be done (a missing binary, a fleet run that failed): the message says
    why, with the command's own error."""
