"""What is asked and what an answer looks like: a study's schema (``schema``), its value
checks (``values``), load-time physics (``physics``) and size limits (``limits``), ``--set``
overrides (``overrides``), assembly of a study and its sweep (``assemble``), discovery and
loading (``load``); its cases and their identity (``cases``), random deployments
(``deployments``), the technique registry (``techniques``), the stage contract of a solver's
answer (``stage``), the outcome vocabulary (``outcomes``) and the canonical JSON of ids
(``jsonvalues``).

Nothing here solves, writes or reads an archive.
"""
