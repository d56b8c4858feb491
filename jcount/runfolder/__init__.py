"""A run folder's format: its files and its metrics arrays."""
