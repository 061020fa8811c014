"""Curation: the episode table and SQL selection, statistics, splits, trimming and re-encoding copies.

Store-level mechanisms (tombstones, merged stores, compaction) live in ``e2data.store``; this package only
reads stores and writes through them.
"""
