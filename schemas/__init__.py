"""pandera models of every frame that flows between stages (see docs/CONTRACTS.md)."""
from .report import SchemaValidationError, ValidationReport, validate
from .streams import STREAM_COLUMNS, STREAM_MODELS

__all__ = ["SchemaValidationError", "ValidationReport", "validate", "STREAM_COLUMNS", "STREAM_MODELS"]
