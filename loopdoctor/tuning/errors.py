"""The one error of the tuning layer: a bad argument, named with its value and what is allowed.

It is a :class:`~loopdoctor.model.ModelInputError`: catching that catches a bad
process model and a bad tuning argument alike.
"""

from __future__ import annotations

from typing import Any

from loopdoctor.model.errors import ModelInputError

__all__ = ["TuningInputError"]


class TuningInputError(ModelInputError):
    """An argument of a tuning function is missing or impossible.

    Parameters
    ----------
    name
        The argument (or evidence field), e.g. ``"ultimate_period"``.
    value
        The offending value (``None`` for a missing one).
    allowed
        What would have been accepted, for a person.
    """

    def __init__(self, name: str, value: Any, allowed: str) -> None:
        super().__init__(name, value, allowed)
