"""Stored results: the MCAP archive of a case (``archive``) and its message codecs and schemas
(``messages``), integrity records (``integrity``), provenance and the code fingerprint
(``provenance``), safe file creation under ``--out`` (``safeio``), and the case store that
finds, verifies, links and claims a case by id anywhere under ``--out`` (``casestore``).
"""
