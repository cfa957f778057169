"""Shared core of the engine stop-start project: configuration, the CAN message layer
(DBC codec, counters, CRC, receive monitor), the bus factory and the ``ess`` CLI.

Both the plant simulator (:mod:`plant_sim`) and the supervisor (:mod:`supervisor`)
import this package; neither imports the other.
"""

__version__ = "0.1.0"
