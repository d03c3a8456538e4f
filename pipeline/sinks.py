"""The Rerun sink modes of a run's live view: one list, read by the CLI (``--rerun``) and by
:class:`pipeline.live.LiveSession` (stdlib only, so that ``--help`` stays fast).

``save``: an ``.rrd`` beside each archive; ``spawn``: a local viewer; ``connect``: a running
viewer at ``--rerun-url``; ``serve``: a web viewer on 127.0.0.1; ``off``: no live view.
"""

RERUN_SINKS = ("save", "spawn", "connect", "serve", "off")
