"""SAE J1939 for the project's nodes and trace tools: pure and clock-free (frames and the time in,
frames out), on python-can-independent :class:`~ess.j1939.ids.Frame` tuples, so the same code runs
on the virtual, udp_multicast and socketcan interfaces and in the in-process lockstep loop.
docs/J1939.md says why the project has its own (small) stack instead of a threaded library.

Modules: :mod:`~ess.j1939.ids` (identifiers), :mod:`~ess.j1939.name` (NAME),
:mod:`~ess.j1939.address` (address claim), :mod:`~ess.j1939.dtc` (DTCs, DM1/DM2, the store),
:mod:`~ess.j1939.tp` (BAM sender, BAM/CMDT reassembly), :mod:`~ess.j1939.stack` (one node's
stack), :mod:`~ess.j1939.params` (``config/j1939.toml``).
"""

from ess.j1939.address import AddressClaimer, ClaimEvent, address_claimed_frame, request_frame
from ess.j1939.dtc import DiagnosticStore, DmContent, Dtc, DtcDef, decode_dm, decode_dtc, encode_dm, encode_dtc
from ess.j1939.ids import GLOBAL, NULL, Frame, J1939Id, is_pdu1, make_id, parse_id, pgn_of
from ess.j1939.name import Name
from ess.j1939.stack import J1939Stack, Received, RequestEvent
from ess.j1939.tp import BamSender, TpDrop, TpMessage, TpReceiver, TpTimes

__all__ = [
    "AddressClaimer", "ClaimEvent", "address_claimed_frame", "request_frame",
    "DiagnosticStore", "DmContent", "Dtc", "DtcDef", "decode_dm", "decode_dtc", "encode_dm", "encode_dtc",
    "GLOBAL", "NULL", "Frame", "J1939Id", "is_pdu1", "make_id", "parse_id", "pgn_of",
    "Name", "J1939Stack", "Received", "RequestEvent", "BamSender", "TpDrop", "TpMessage", "TpReceiver", "TpTimes",
]
