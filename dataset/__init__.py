"""Condition-driven verification dataset: primitive library, retrieval, balanced sampling, labels, shards,
token cache (design.md section 3, steps 3-4).

The names below are imported on first use, so the argument parsers stay quick to load."""
import importlib

_EXPORTS = {
    "build_dataset": "dataset.build", "export_candidates": "dataset.build", "finalize_dataset": "dataset.finalize",
    "merge_datasets": "dataset.finalize", "DatasetConfig": "dataset.config", "PrimitiveLibrary": "dataset.library",
    "build_library": "dataset.library", "load_dataset": "dataset.reader", "read_manifest": "dataset.reader",
    "dataset_stats": "dataset.stats", "format_stats": "dataset.stats", "TokenCache": "dataset.token_cache",
    "build_token_cache": "dataset.token_cache",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'dataset' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
