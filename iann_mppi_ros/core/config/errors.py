"""The errors of the configuration: each carries the key it is about and the reason apart."""

from __future__ import annotations

from pathlib import Path


class ConfigError(ValueError):
    """A parameter is unknown, has the wrong type or an invalid value. ``key`` names it (a
    dotted parameter name), ``reason`` says what is wrong with it."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"parameter '{key}': {message}")
        self.key = key
        self.reason = message

    def within(self, prefix: str) -> ConfigError:
        """The same error for the config nested at ``prefix`` (``horizon`` -> ``planner.horizon``);
        unchanged when the key already lies there."""
        if not prefix or self.key.startswith(prefix + "."):
            return self
        return ConfigError(f"{prefix}.{self.key}", self.reason)


class ParamsFileError(ConfigError):
    """A params file as a whole is unusable (unreadable, or no section for the node)."""

    def __init__(self, path: str | Path, message: str) -> None:
        ValueError.__init__(self, f"params file '{path}': {message}")
        self.key = str(path)
        self.reason = message

    def within(self, prefix: str) -> ConfigError:
        return self  # about a file, not a parameter
