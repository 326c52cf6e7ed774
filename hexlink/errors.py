"""Typed errors, raised early and naming the offending field."""

from __future__ import annotations


class HexlinkError(Exception):
    """Base of every error hexlink raises on purpose."""


class ConfigError(HexlinkError, ValueError):
    """A configuration file is missing, unreadable or invalid.

    ``str(err)`` is one line: ``FILE: FIELD: what is wrong``.
    """

    def __init__(self, path: str, field: str, problem: str):
        self.path = path
        self.field = field
        self.problem = problem
        super().__init__(f"{path}: {field}: {problem}")


class GeometryError(HexlinkError, ValueError):
    """A rotor geometry cannot be decoupled (a reduced matrix loses rank)."""

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")
