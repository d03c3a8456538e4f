"""Running studies: one case (``runner``), a sweep of cases (``sweep``) on a Dask cluster
(``executor``), observed by the progress bar (``progress``) and the Rerun live view
(``live``); ``verify`` flies archived plans through random channels; ``synthetic`` is a
stage that solves nothing, for tests and benchmarks of the observers.

Kept import-free (stdlib only), so that the CLI reads :data:`RERUN_SINKS` for ``--help``
without loading numpy.
"""

#: the Rerun sink modes of a run's live view, the one list the CLI's ``--rerun`` offers:
#: ``save``, an ``.rrd`` beside each archive; ``spawn``, a local viewer; ``connect``, a running
#: viewer at ``--rerun-url``; ``serve``, a web viewer on 127.0.0.1; ``off``, no live view
RERUN_SINKS = ("save", "spawn", "connect", "serve", "off")
