"""The one error of the tuning layer (defined in :mod:`loopdoctor.errors`, re-exported here).

It is a :class:`~loopdoctor.errors.ModelInputError`: catching that catches a bad
process model and a bad tuning argument alike.
"""

from __future__ import annotations

from loopdoctor.errors import TuningInputError

__all__ = ["TuningInputError"]
