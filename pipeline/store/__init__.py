"""Stored results: the MCAP archive of a case (``archive``) and its message codecs and schemas
(``messages``), integrity records (``integrity``), provenance and the code fingerprint
(``provenance``), and safe file creation under ``--out`` (``safeio``).
"""
