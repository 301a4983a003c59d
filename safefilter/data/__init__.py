"""Drive data: the transition dataset schema and file format (collection and labelling build on it)."""

from safefilter.data.dataset import (
    DIFFICULTY_NAMES,
    FIELDS,
    FORMAT,
    REASON_FLAGS,
    SCHEMA_VERSION,
    DatasetMetadata,
    FieldSpec,
    TransitionDataset,
    balance,
    concat,
    split_by_testbed,
)

__all__ = [
    "SCHEMA_VERSION",
    "FORMAT",
    "FIELDS",
    "REASON_FLAGS",
    "DIFFICULTY_NAMES",
    "FieldSpec",
    "DatasetMetadata",
    "TransitionDataset",
    "split_by_testbed",
    "balance",
    "concat",
]
