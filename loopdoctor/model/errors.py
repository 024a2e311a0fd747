"""The one error of the process model (defined in :mod:`loopdoctor.errors`, re-exported here)."""

from __future__ import annotations

from loopdoctor.errors import ModelInputError

__all__ = ["ModelInputError"]
