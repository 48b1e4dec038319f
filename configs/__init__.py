"""Experiment configs: one `get_config(arg)` per file, shared fields in
common.py."""
