"""The supervisor's protection state on disk: written atomically on every change, restored on start.

What is kept (issue 14, item 2): the ESS state, the attempt count, the cool-down and lockout
deadline, the stops of the last hour, the time the engine has been off, the lock-lever memory,
the counters and the last crank's lowest battery voltage - the snapshot of
:meth:`supervisor.stop_start.controller.EssController.snapshot` plus the node's crank voltage.

Format: one JSON document, ``<state dir>/supervisor-state.json``::

    {"format": "ess-supervisor-state", "version": 1, "snapshot_version": 1,
     "identity": {"machine_id": "...", "dbc_sha256": "..."},
     "written": {"wall_s": 1765800000.123, "boot_id": "...", "boottime_s": 1234.567},
     "supervisor": {"ess": {...EssController.snapshot()...}, "crank_min_V": 10.8 | null,
                    "j1939": {"name": "0x...", "address": 39 | null,
                              "dtcs": {"active": {fault: [oc, since_s]}, "previous": {...}, "suppressed": [...]}}},
     "sha256": "<sha256 of the document without this key, canonical JSON>"}

``supervisor.j1939`` (issue 18: the DTCs survive a restart with the protection state, and a
restarted supervisor re-claims the address it held) is optional: a file without it (written
before it existed) is read as before - no DTCs, the preferred address claimed - and a reader that
does not know it ignores it, so the format stays version 1.  A ``j1939`` part that cannot be read
(an unknown fault name, a count out of range) is refused on its own: the protection state is
still restored, the DTCs start empty (supervisor/process.py logs it).

Why a JSON file written by temp + fsync + rename, not SQLite in WAL mode: the state is one record
of < 1 kB rewritten whole a few times a minute at most (on a state change), read once at start;
rename(2) over the old file is atomic on POSIX file systems, so a reader sees the old or the new
document, never a mix, and after the directory's fsync the new one survives a power cut.  The
file can be read with ``cat`` on the gateway; SQLite would add a library, a WAL and a shm file
and checkpointing for no concurrency this file has.

Time: the snapshot's times are ages and remaining durations at the moment of writing, with the
moment stamped three ways.  At start the time away is

* the same boot (``boot_id`` equal): ``CLOCK_BOOTTIME`` now minus then - monotonic, counts
  suspend, immune to wall-clock steps;
* another boot: the wall-clock difference, clamped at 0 - a clock that went backwards never
  shortens a deadline or ages a stop out of the hour's window.  A wall clock that was wrong
  (ahead) at the moment of writing and corrected before the reboot can shorten a cool-down by
  its error; LOCKOUT itself is a state, not a deadline, and still needs a key cycle.

Refused (one logged line, then the conservative start - cool-down running, no ESS stop until the
next key cycle): a file that is not a JSON object of this format and version, whose checksum does
not match, written by another machine (``/etc/machine-id``) or against another DBC (its SHA-256).
A missing file is a clean first start.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from supervisor.stop_start.controller import EssController

log = logging.getLogger(__name__)

FORMAT = "ess-supervisor-state"
VERSION = 1
FILE_NAME = "supervisor-state.json"


@dataclass(frozen=True)
class Stamp:
    """A moment on the three clocks that may survive the process."""

    wall_s: float
    boot_id: str
    boottime_s: float

    @classmethod
    def now(cls) -> Stamp:
        return cls(time.time(), boot_id(), time.clock_gettime(time.CLOCK_BOOTTIME))


def boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def machine_id() -> str:
    for p in ("/etc/machine-id", "/var/lib/dbus/machine-id"):
        try:
            v = Path(p).read_text().strip()
        except OSError:
            continue
        if v:
            return v
    return "host:" + socket.gethostname()


def identity(dbc_file: str | Path) -> dict[str, str]:
    """Who may read a state file: this machine, against this DBC."""
    return {"machine_id": machine_id(), "dbc_sha256": hashlib.sha256(Path(dbc_file).read_bytes()).hexdigest()}


def elapsed_s(then: dict[str, Any], now: Stamp) -> tuple[float, str]:
    """Seconds since the stamp ``then`` (never negative), and which clock said so."""
    if then.get("boot_id") and then.get("boot_id") == now.boot_id:
        return max(0.0, now.boottime_s - float(then["boottime_s"])), "boot clock"
    return max(0.0, now.wall_s - float(then["wall_s"])), "wall clock (another boot)"


def _checksum(doc: dict[str, Any]) -> str:
    body = {k: v for k, v in doc.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


@dataclass(frozen=True)
class Loaded:
    """What :meth:`StateStore.load` found.

    ``status``: ``"missing"`` (clean first start), ``"restored"`` (``state`` is the document's
    ``supervisor`` part, ``elapsed_s`` the time away) or ``"refused"`` (``reason`` says why:
    conservative start)."""

    status: str
    state: dict[str, Any] | None = None
    elapsed_s: float = 0.0
    reason: str = ""


class StateStore:
    """The state file in ``directory``, for this machine and DBC."""

    def __init__(self, directory: str | Path, ident: dict[str, str]) -> None:
        self.dir = Path(directory)
        self.path = self.dir / FILE_NAME
        self.identity = dict(ident)
        self.writes = 0
        self.write_errors = 0

    def load(self, now: Stamp | None = None) -> Loaded:
        now = now or Stamp.now()
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return Loaded("missing")
        except OSError as exc:
            return Loaded("refused", reason=f"cannot read {self.path}: {exc.strerror or exc}")
        try:
            doc = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as exc:
            return Loaded("refused", reason=f"{self.path} is not JSON ({exc.__class__.__name__}: {exc})")
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            return Loaded("refused", reason=f"{self.path} is not an {FORMAT} file")
        if doc.get("version") != VERSION:
            return Loaded("refused", reason=f"{self.path} has format version {doc.get('version')!r}, this supervisor reads {VERSION}")
        if doc.get("sha256") != _checksum(doc):
            return Loaded("refused", reason=f"{self.path} fails its checksum (corrupt)")
        ident = doc.get("identity") or {}
        if ident.get("machine_id") != self.identity["machine_id"]:
            return Loaded("refused", reason=f"{self.path} was written on another machine (machine-id {ident.get('machine_id')!r})")
        if ident.get("dbc_sha256") != self.identity["dbc_sha256"]:
            return Loaded("refused", reason=f"{self.path} was written against another DBC (sha256 {str(ident.get('dbc_sha256'))[:12]}...)")
        if doc.get("snapshot_version") != EssController.SNAPSHOT_VERSION:
            return Loaded("refused", reason=f"{self.path} holds ESS snapshot version {doc.get('snapshot_version')!r}")
        state, written = doc.get("supervisor"), doc.get("written")
        if not isinstance(state, dict) or not isinstance(state.get("ess"), dict) or not isinstance(written, dict):
            return Loaded("refused", reason=f"{self.path} lacks the supervisor state")
        try:
            gone, _ = elapsed_s(written, now)
        except (KeyError, TypeError, ValueError):
            return Loaded("refused", reason=f"{self.path} has no valid time stamp")
        return Loaded("restored", state=state, elapsed_s=gone)

    def save(self, state: dict[str, Any], now: Stamp | None = None) -> bool:
        """Write ``state`` atomically (temp file, fsync, rename, fsync of the directory).

        An error is logged and counted, never raised: the loop goes on (the next change tries
        again), and the state on disk stays the last complete one."""
        now = now or Stamp.now()
        doc: dict[str, Any] = {
            "format": FORMAT,
            "version": VERSION,
            "snapshot_version": EssController.SNAPSHOT_VERSION,
            "identity": self.identity,
            "written": {"wall_s": now.wall_s, "boot_id": now.boot_id, "boottime_s": now.boottime_s},
            "supervisor": state,
        }
        doc["sha256"] = _checksum(doc)
        tmp = self.path.with_name(f".{FILE_NAME}.{os.getpid()}.tmp")
        try:
            data = json.dumps(doc, sort_keys=True, indent=1, allow_nan=False).encode()
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
            dfd = os.open(self.dir, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except (OSError, ValueError) as exc:
            self.write_errors += 1
            if self.write_errors == 1 or self.write_errors % 100 == 0:
                log.error("cannot write the state file %s (%d failures): %s", self.path, self.write_errors, exc)
            try:
                tmp.unlink()
            except OSError:
                pass
            return False
        self.writes += 1
        return True

    def set_aside(self) -> Path | None:
        """Move a refused file out of the way (kept for diagnosis as ``*.refused``)."""
        dest = self.path.with_name(FILE_NAME + ".refused")
        try:
            os.replace(self.path, dest)
        except OSError:
            return None
        return dest


def finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None
