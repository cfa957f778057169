"""The progress bar of the command-line tools: :class:`ess.progress.Progress` (it lives in the
shared core so that ``ess run`` and ``ess start`` in :mod:`sim`, which import no tool, draw the
same bar)."""

from __future__ import annotations

from ess.progress import Progress

__all__ = ["Progress"]
