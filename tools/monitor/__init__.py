"""``ess monitor``: a live decoded view of the machine's bus (or of a trace, at a chosen speed).

:mod:`tools.monitor.state` is the pure part (frames and their timestamps in, a snapshot out);
:mod:`tools.monitor.view` draws a snapshot (Rich); :mod:`tools.monitor.cli` is the thin loop.
"""
