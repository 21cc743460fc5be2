"""Identification: from logged runs to an identified parameter set (docs/identification.md).
Imports every layer below it."""
