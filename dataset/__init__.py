"""Condition-driven verification dataset: primitive library, retrieval, balanced sampling, labels, shards,
token cache (design.md section 3, steps 3-4)."""
from dataset.build import build_dataset, export_candidates, finalize_dataset, merge_datasets
from dataset.config import DatasetConfig
from dataset.library import PrimitiveLibrary, build_library
from dataset.reader import load_dataset, read_manifest
from dataset.stats import dataset_stats, format_stats
from dataset.token_cache import TokenCache, build_token_cache

__all__ = [
    "DatasetConfig", "PrimitiveLibrary", "TokenCache", "build_dataset", "build_library", "build_token_cache",
    "dataset_stats", "export_candidates", "finalize_dataset", "format_stats", "load_dataset", "merge_datasets",
    "read_manifest",
]
