"""The DBC codec (ess/messages.py): round trips, cantools agreement, the generated fast paths."""

from __future__ import annotations

import math

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc_strategies import CODEC, message_and_values
from ess.e2e import crc8_j1850, e2e_crc
from ess.messages import COUNTER_SIGNAL, CRC_SIGNAL, STEP_SIGNALS, EncodeError, Transmitter
from ess.paths import dbc_path
from ess.receive import Decoded, Receiver


@settings(max_examples=600, suppress_health_check=[HealthCheck.too_slow])
@given(message_and_values(), st.integers(0, 15))
def test_round_trip_every_message_and_agree_with_cantools(mv: tuple[str, dict], start_counter: int) -> None:
    name, values = mv
    md = CODEC.by_name[name]
    tx = Transmitter(CODEC)
    tx._counters[name] = start_counter
    msg = tx.frame(name, values, timestamp=12.5)
    assert msg.is_extended_id and msg.dlc == md.dlc
    rx = Receiver(CODEC)
    got = rx.receive(msg)
    assert isinstance(got, Decoded), got
    ref = CODEC.db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
    for k, v in values.items():
        assert got.signals[k] == pytest.approx(v, abs=1e-9)
        assert ref[k] == pytest.approx(v, abs=1e-9)
    if md.protected:
        assert got.signals[COUNTER_SIGNAL] == (start_counter + 1) & 0xF
        assert ref[CRC_SIGNAL] == got.signals[CRC_SIGNAL]


def test_encode_rejects_out_of_range_missing_and_unknown() -> None:
    tx = Transmitter(CODEC)
    base = dict(SolenoidCmd=0, StarterMode=0, InjectionEnable=1, StarterTorqueCmd=0.0, FuelMassCmd=10.0, StepEcho=1)
    with pytest.raises(EncodeError, match=r"FuelMassCmd: 151.0 outside \[0.0, 150.0\] mg"):
        tx.frame("SUP_ENGINE_CMD", {**base, "FuelMassCmd": 151.0})
    with pytest.raises(EncodeError, match="missing signal StepEcho"):
        tx.frame("SUP_ENGINE_CMD", {k: v for k, v in base.items() if k != "StepEcho"})
    with pytest.raises(EncodeError, match="unknown signal"):
        tx.frame("SUP_ENGINE_CMD", {**base, "Bogus": 1})
    with pytest.raises(EncodeError, match="NaN|outside"):
        tx.frame("SUP_ENGINE_CMD", {**base, "StarterTorqueCmd": float("nan")})
    with pytest.raises(EncodeError, match="is transmitted by PLANT"):
        Transmitter(CODEC, "SUPERVISOR").frame("EEC1", {"EngineSpeed": 800})
    # choices by name are the DBC value table
    m = tx.frame("SUP_ENGINE_CMD", {**base, "StarterMode": "TORQUE"})
    assert CODEC.db.decode_message(m.arbitration_id, m.data)["StarterMode"] == "TORQUE"


def test_dbc_loads_strict_and_matches_codec() -> None:
    db = cantools.database.load_file(str(dbc_path()), strict=True)
    assert {m.name for m in db.messages} == set(CODEC.by_name)


def test_generated_fast_paths_equal_the_general_codec() -> None:
    """encode/decode_raw/check_and_decode and the CRC run generated straight-line code per
    message; on any input - random payloads, in-range values, NaN, None, choice names,
    out-of-range, missing and extra signals - they give exactly what the plan-driven general path gives (bytes, values and types, or the
    same EncodeError message)."""
    import random

    c = CODEC
    rng = random.Random(0)
    for _ in range(5000):
        md = rng.choice(list(c.by_name.values()))
        data = bytes(rng.getrandbits(8) for _ in range(md.dlc))
        a, b = c.decode_raw(md, data), c._decode_general(md, data)
        assert a == b and all(type(a[k]) is type(b[k]) for k in a), md.name
        assert c.decode_checked(md, data) == (b, c.implausible_signal(md, b)), md.name
        if md.protected:
            crc = e2e_crc(md.frame_id, data)
            assert crc == crc8_j1850(md.frame_id.to_bytes(4, "big") + data[1:])
            assert c._crc_fast[md.name](int.from_bytes(data, "little")) == crc, md.name
        expect = (b, c.implausible_signal(md, b)) if c.check_crc(md, data) else None
        assert c.check_and_decode(md, data) == expect, md.name
        vals: dict[str, object] = {}
        for sd in md.signals:
            if md.protected and sd.name in ("Crc", "Counter"):
                continue
            r = rng.random()
            if r < 0.02:
                v: object = None
            elif r < 0.04:
                v = math.nan
            elif r < 0.06 and sd.choices:
                v = rng.choice(list(sd.choices.values()))
            elif r < 0.08:
                v = sd.maximum + 10 * sd.scale
            else:
                v = rng.uniform(sd.minimum, sd.maximum)
            vals[sd.name] = v
        if rng.random() < 0.03 and vals:
            vals.pop(next(iter(vals)))
        if rng.random() < 0.02:
            vals["Bogus"] = 1.0
        ctr = rng.randrange(16) if md.protected else None

        def run(f):  # noqa: ANN001, ANN202
            try:
                return f(md.name, vals, ctr)
            except EncodeError as e:
                return ("error", str(e))

        assert run(c.encode) == run(c._encode_general), (md.name, vals)


def test_remembered_signals_and_payloads_equal_the_general_codec() -> None:
    """The generated encoders remember each signal's last value and bits, the decoders their
    last payload without Crc and Counter: on runs of frames where most values repeat - one
    signal changed at a time, the same number as int, float, bool, numpy float or -0.0, a value
    that becomes invalid and valid again, payloads that differ only in Crc and Counter or in one
    other bit - they give exactly what the plan-driven general path gives."""
    import random

    import numpy as np

    c = CODEC
    rng = random.Random(1)
    for md in c.by_name.values():
        free = [sd for sd in md.signals if not (md.protected and sd.name in ("Crc", "Counter"))]
        vals: dict[str, object] = {sd.name: sd.minimum for sd in free}
        data = bytearray(rng.getrandbits(8) for _ in range(md.dlc))
        for _ in range(400):
            sd = rng.choice(free)
            r = rng.random()
            v = vals[sd.name]
            num = isinstance(v, (int, float)) and not math.isnan(v)
            if r < 0.3 or not num:
                pass  # the same values again
            elif r < 0.4:
                v = int(v) if float(v).is_integer() else v  # the same number as another type
            elif r < 0.45:
                v = np.float64(v)
            elif r < 0.5:
                v = bool(v) if v in (0, 1) else v
            elif r < 0.55:
                v = -0.0 if v == 0 else v
            elif r < 0.6:
                v = math.nan
            elif r < 0.62:
                v = sd.maximum + 10 * sd.scale
            elif r < 0.65:  # an int just outside (or at) the range: the integer path's bounds
                v = rng.choice([int(math.floor(sd.maximum)) + rng.randrange(3), int(math.ceil(sd.minimum)) - rng.randrange(3)])
            elif r < 0.7 and sd.choices:
                v = rng.choice(list(sd.choices.values()))
            else:
                v = rng.uniform(sd.minimum, sd.maximum)
            vals[sd.name] = v
            ctr = rng.randrange(16) if md.protected else None
            send = dict(vals)
            if rng.random() < 0.15:  # a signal left out (J1939: "not available"; protected: an error)
                send.pop(rng.choice(list(send)))
            if rng.random() < 0.03:
                send["Bogus"] = 1.0
            try:
                got: object = c.encode(md.name, send, ctr)
            except EncodeError as e:
                got = ("error", str(e))
            try:
                want: object = c._encode_general(md.name, send, ctr)
            except EncodeError as e:
                want = ("error", str(e))
            assert got == want, (md.name, send)
            if isinstance(want, tuple):
                vals[sd.name] = rng.uniform(sd.minimum, sd.maximum)  # valid again
            # decode: the same content with a new counter and CRC, or one bit flipped
            q = rng.random()
            if q < 0.5 and md.protected:
                data[1] = (data[1] & 0xF0) | rng.randrange(16)
                for st_sd in md.signals:  # the step counters change in every frame too
                    if st_sd.name in STEP_SIGNALS and rng.random() < 0.7:
                        w = int.from_bytes(data, "little") & ~(st_sd.mask << st_sd.start)
                        data = bytearray((w | (rng.getrandbits(st_sd.length) << st_sd.start)).to_bytes(md.dlc, "little"))
                data[0] = e2e_crc(md.frame_id, data)
            elif q < 0.5:
                pass
            elif q < 0.8:
                bit = rng.randrange(8 * md.dlc)
                data[bit // 8] ^= 1 << (bit % 8)
            else:
                data = bytearray(rng.getrandbits(8) for _ in range(md.dlc))
            b = c._decode_general(md, data)
            a = c.decode_raw(md, data)
            assert a == b and all(type(a[k]) is type(b[k]) for k in a), md.name
            assert c.decode_checked(md, data) == (b, c.implausible_signal(md, b)), md.name
            expect = (b, c.implausible_signal(md, b)) if c.check_crc(md, data) else None
            got_cd = c.check_and_decode(md, bytes(data))
            assert got_cd == expect, md.name
            if got_cd is not None:
                got_cd[0]["Crc" if md.protected else next(iter(got_cd[0]))] = "mutated by a caller"
                assert c.decode_raw(md, data) == b  # a caller's dict is its own


def test_transmitted_frames_are_the_messages_python_can_builds() -> None:
    """Transmitter.frame sets the can.Message slots directly: every slot as python-can's own
    constructor sets it (value and type), and the message behaves as one (equal, printable,
    DLC from the payload)."""
    import ess.messages as m

    tx = Transmitter(CODEC, "PLANT")
    f = tx.frame("ET1", {"EngCoolantTemp": 80.0}, timestamp=2.5)
    ref = can.Message(arbitration_id=f.arbitration_id, is_extended_id=True, data=bytes(f.data), timestamp=2.5)
    assert m._same_message(f, ref)
    assert f.equals(ref) and str(f) == str(ref) and f.dlc == CODEC.by_name["ET1"].dlc
    assert not m._same_message(f, can.Message(arbitration_id=f.arbitration_id, is_extended_id=True, data=bytes(f.data), timestamp=2.0))
    assert m.new_message is m._message_fast  # this python-can: the direct path is the one that runs
