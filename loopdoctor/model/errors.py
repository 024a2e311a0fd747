"""The one error of the process model: a bad argument, named with its value and what is allowed."""

from __future__ import annotations

from typing import Any

from loopdoctor.errors import InputError

__all__ = ["ModelInputError"]


class ModelInputError(InputError, ValueError):
    """An argument of a process model is missing or impossible.

    Parameters
    ----------
    name
        The argument, e.g. ``"poles"``.
    value
        The offending value (``None`` for a missing one).
    allowed
        What would have been accepted, for a person.
    """

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{name} = {value!r}: {allowed}")
