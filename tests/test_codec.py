"""Tests of the DBC, the E2E CRC/counter and the compiled codec (cross-checked with cantools)."""
from __future__ import annotations

import math
import random

import cantools
import pytest

from rtctl.can import codec as C
from rtctl.can.codec import (DEFAULT_DBC, Codec, ControllerState, CtrlStatus, DriveFault,
                             DriveStatus, EStopSource, Estimate, EstimateAssembler, FaultCode,
                             FrameValidator, GpsFixType, TorqueAssembler, Transmitter)
from rtctl.can.e2e import (COUNTER_MODULO, TxCounters, crc8_j1850, crc_constant,
                           e2e_crc, position_tables)


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DEFAULT_DBC))


@pytest.fixture(scope="module")
def codec():
    return Codec.from_dbc()


def frame_with_crc(codec, name, raw_without_crc: int) -> bytes:
    """Any 8-byte payload on a message's ID with a valid E2E CRC (to craft bad frames)."""
    spec = codec.spec(name)
    body = (raw_without_crc & ~0xFF).to_bytes(spec.length, "little")
    return bytes((e2e_crc(spec.data_id, body),)) + body[1:]


# ----------------------------------------------------------------------------- DBC

def test_dbc_ids_ordered_by_priority(db):
    ids = {m.name: m.frame_id for m in db.messages}
    torque = [ids[f"TorqueCmd{i}"] for i in range(1, 5)]
    estimates = [ids[n] for n in ("EstimateX", "EstimateY", "EstimateYaw", "EstimateTime",
                                  "GpsPosition", "GpsFixInfo", "GyroYawRate",
                                  "WheelSpeedsFront", "WheelSpeedsRear")]
    status = [ids["CtrlStatus"], ids["DriveStatus"]]
    assert min(ids.values()) == ids["EStop"]
    assert ids["EStop"] < ids["Sync"] < min(torque)
    assert max(torque) < min(estimates)
    assert max(estimates) < min(status)
    assert len(set(ids.values())) == len(ids)


def test_dbc_frames_classic_standard_dlc8_with_e2e(db):
    assert {"RTCTL", "FIRMWARE", "ESTIMATOR", "SENSORS", "SIM"} <= {n.name for n in db.nodes}
    data_ids = set()
    for m in db.messages:
        assert not m.is_extended_frame and not m.is_fd and m.frame_id <= 0x7FF
        assert m.length == 8, m.name
        sig = {s.name: s for s in m.signals}
        assert (sig["CRC"].start, sig["CRC"].length) == (0, 8), m.name
        assert (sig["Counter"].start, sig["Counter"].length, sig["Counter"].maximum) == (8, 4, 14)
        assert m.comment, m.name
        assert all(s.comment for s in m.signals), m.name
        data_ids.add(m.dbc.attributes["E2EDataID"].value)
    assert len(data_ids) == len(db.messages)


def test_dbc_resolution_and_range(db):
    t = db.get_message_by_name("TorqueCmd1").get_signal_by_name("Torque")
    assert t.scale <= 0.01 and t.minimum <= -130 and t.maximum >= 130 and t.unit == "N.m"
    assert -(2 ** 15) * t.scale <= t.minimum and (2 ** 15 - 1) * t.scale >= t.maximum
    for name, sig, res, rng in [("EstimateX", "X", 1e-4, 1000), ("EstimateY", "Y", 1e-4, 1000),
                                ("EstimateYaw", "Theta", 1e-4, math.pi), ("EstimateX", "Vx", 1e-3, 2),
                                ("EstimateY", "Vy", 1e-3, 2), ("EstimateYaw", "W", 1e-3, 6.3)]:
        s = db.get_message_by_name(name).get_signal_by_name(sig)
        assert s.scale <= res and s.minimum <= -rng and s.maximum >= rng, (name, sig)
        assert s.maximum <= (2 ** (s.length - 1) - 1) * s.scale  # DBC range fits the bits


def test_enums_match_dbc_value_tables(db):
    def choices(msg, sig):
        return {int(k): str(v) for k, v in db.get_message_by_name(msg).get_signal_by_name(sig).choices.items()}

    for enum, msg, sig in [(ControllerState, "CtrlStatus", "State"), (FaultCode, "CtrlStatus", "Fault"),
                           (FaultCode, "EStop", "Reason"), (DriveFault, "DriveStatus", "Fault"),
                           (EStopSource, "EStop", "Source"), (GpsFixType, "GpsFixInfo", "FixType")]:
        assert choices(msg, sig) == {e.value: e.name for e in enum}, (msg, sig)


# ----------------------------------------------------------------------------- CRC / counter

def test_crc8_j1850_check_values():
    assert crc8_j1850(b"123456789") == 0x4B
    assert crc8_j1850(b"") == 0x00
    # AUTOSAR CRC library test vectors for CRC8 (SAE J1850)
    for hexdata, crc in [("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79), ("00FF5511", 0xB8),
                         ("332255AABBCCDDEEFF", 0xCB), ("926B55", 0x8C), ("FFFFFFFF", 0x74)]:
        assert crc8_j1850(bytes.fromhex(hexdata)) == crc, hexdata


def test_crc_against_independent_implementation():
    crccheck = pytest.importorskip("crccheck.crc")
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
        assert crc8_j1850(data) == crccheck.Crc8SaeJ1850.calc(data)


def test_e2e_crc_covers_data_id_low_then_high():
    frame = bytes([0, 0x12, 3, 4, 5, 6, 7, 8])
    assert e2e_crc(0xA123, frame) == crc8_j1850(bytes([0x23, 0xA1]) + frame[1:])
    assert e2e_crc(0xA123, frame) != e2e_crc(0xA124, frame)


def test_position_tables_equal_bytewise_crc():
    rng = random.Random(2)
    for length in (2, 3, 5, 8):
        tables = position_tables(length)
        for _ in range(300):
            did = rng.randrange(0x10000)
            frame = bytes([0] + [rng.randrange(256) for _ in range(length - 1)])
            raw = int.from_bytes(frame, "little")
            crc = crc_constant(did, length)
            for j, t in enumerate(tables):
                crc ^= t[(raw >> 8 * (1 + 2 * j)) & (len(t) - 1)]
            assert crc == e2e_crc(did, frame)


def test_tx_counters_wrap():
    c = TxCounters()
    seq = [c.next(0x100) for _ in range(32)]
    assert seq[:16] == list(range(15)) + [0] and max(seq) == 14
    assert c.next(0x101) == 0  # per ID
    assert COUNTER_MODULO == 15


# ----------------------------------------------------------------------------- cantools cross-check

def random_raw(rng, spec_sig):
    choice = rng.random()
    if choice < 0.1:
        return spec_sig.raw_min
    if choice < 0.2:
        return spec_sig.raw_max
    if choice < 0.25 and spec_sig.raw_min <= 0 <= spec_sig.raw_max:
        return 0
    return rng.randint(spec_sig.raw_min, spec_sig.raw_max)


@pytest.mark.parametrize("name", [m.name for m in cantools.database.load_file(str(DEFAULT_DBC)).messages])
def test_every_frame_matches_cantools(codec, db, name):
    spec = codec.spec(name)
    msg = db.get_message_by_name(name)
    rng = random.Random(name)
    for _ in range(400):
        counter = rng.randrange(15)
        values = tuple(s.to_phys(random_raw(rng, s)) for s in spec.signals)
        ours = codec.encode(name, values, counter)
        # cantools decodes our bytes to the same values, counter and CRC
        ref = msg.decode(ours, decode_choices=False)
        assert ref["Counter"] == counter and ref["CRC"] == ours[0]
        for s, v in zip(spec.signals, values):
            assert ref[s.name] == pytest.approx(v, abs=abs(s.scale) * 1e-6), s.name
        # cantools encodes the same values (with our CRC and counter) to the same bytes
        full = dict(zip(spec.fields, values), CRC=ours[0], Counter=counter)
        assert msg.encode(full, strict=True) == ours
        # and we decode what cantools encoded back to the same values
        got_name, got_counter, got = codec.decode(spec.frame_id, msg.encode(full))
        assert (got_name, got_counter) == (name, counter)
        for s, v, g in zip(spec.signals, values, got):
            assert g == pytest.approx(v, abs=abs(s.scale) * 1e-6)
            assert type(g) is int if (s.scale, s.offset) == (1, 0) else True
        # rounding: any value within half a step encodes to the same raw value
        jitter = tuple(v + s.scale * rng.uniform(-0.49, 0.49) if s.scale != 1 else v
                       for s, v in zip(spec.signals, values))
        if all(s.raw_min <= s.to_raw(j) <= s.raw_max for s, j in zip(spec.signals, jitter)):
            assert codec.encode(name, jitter, counter) == ours


def test_encode_accepts_mapping(codec):
    a = codec.encode("TorqueCmd2", {"Enable": 1, "Tick": 9, "Torque": -3.25}, 4)
    assert a == codec.encode("TorqueCmd2", (1, 9, -3.25), 4)
    assert codec.decode(0x101, a) == ("TorqueCmd2", 4, (1, 9, -3.25))


@pytest.mark.parametrize("values, counter, match", [
    ((1, 1, 130.01), 0, r"TorqueCmd1\.Torque = 130\.01 is outside \[-130\.0, 130\.0\] N\.m"),
    ((1, 1, float("nan")), 0, "Torque = nan"),
    ((1, 1, float("inf")), 0, "Torque = inf"),
    ((1, 2 ** 32, 0.0), 0, "Tick"),
    ((2, 1, 0.0), 0, "Enable"),
    ((1, 1, "x"), 0, "Torque"),
    ((1, 1), 0, "expected 3 values"),
    ((1, 1, 0.0), 15, "counter"),
    ((1, 1, 0.0), -1, "counter"),
])
def test_encode_errors_are_clear_value_errors(codec, values, counter, match):
    with pytest.raises(ValueError, match=match):
        codec.encode("TorqueCmd1", values, counter)


def test_generated_source_is_available(codec):
    src = codec.spec("EstimateX").source
    assert "def decoder(data)" in src and "def encoder(values, counter)" in src


def test_dbc_that_breaks_the_rules_is_refused(tmp_path):
    text = DEFAULT_DBC.read_text()
    bad = tmp_path / "no_e2e.dbc"
    bad.write_text(text.replace('BA_ "E2EDataID" BO_ 32 40992;', ""))
    with pytest.raises(ValueError, match="Sync: missing E2EDataID"):
        Codec.from_dbc(bad)
    moved = tmp_path / "moved_crc.dbc"
    moved.write_text(text.replace(
        'BO_ 32 Sync: 8 SIM\n SG_ CRC : 0|8@1+', 'BO_ 32 Sync: 8 SIM\n SG_ CRC : 56|8@1+').replace(
        " SG_ Period : 48|16@1+ (1e-06,0)", " SG_ Period : 48|8@1+ (1e-06,0)"))
    with pytest.raises(ValueError, match="CRC at bits 0..7"):
        Codec.from_dbc(moved)


# ----------------------------------------------------------------------------- validator

def test_each_reject_reason_is_produced_and_counted(codec):
    tx = Transmitter(codec)
    v = FrameValidator(codec, max_delta=2)
    tid = codec.frame_id("TorqueCmd1")
    frames = [tx.frame("TorqueCmd1", (1, t, 1.0)) for t in range(20)]  # counters 0..14, 0..4

    assert v.check(*frames[0]) == ("TorqueCmd1", (1, 0, 1.0))
    assert v.check(0x7FF, frames[1][1]) is None and v.last_reason == "unknown_id"
    assert v.check(tid, frames[1][1][:7]) is None and v.last_reason == "wrong_length"
    assert v.check(tid, frames[1][1] + b"\0") is None and v.last_reason == "wrong_length"
    corrupt = bytearray(frames[1][1])
    corrupt[5] ^= 0x10
    assert v.check(tid, bytes(corrupt)) is None and v.last_reason == "bad_crc"
    wrong_id = codec.frame_id("TorqueCmd2")  # right bytes on the wrong ID: data ID differs
    assert v.check(wrong_id, frames[1][1]) is None and v.last_reason == "bad_crc"
    assert v.check(*frames[0]) is None and v.last_reason == "repeated_counter"
    assert v.check(*frames[1]) is not None
    assert v.check(*frames[1]) is None and v.last_reason == "repeated_counter"
    assert v.check(*frames[5]) is None and v.last_reason == "counter_jump"  # +4 > max_delta
    assert v.check(*frames[6]) is not None  # resynchronised on the jumped-to value
    assert v.check(*frames[8]) is not None and v.lost == 1  # +2: one lost frame, accepted
    too_big = (9 << 8) | (1 << 12) | (8 << 16) | ((26001 & 0xFFFF) << 48)  # 130.005 N m
    assert v.check(tid, frame_with_crc(codec, "TorqueCmd1", too_big)) is None
    assert v.last_reason == "out_of_range"
    counter15 = (15 << 8) | (1 << 12)
    assert v.check(tid, frame_with_crc(codec, "TorqueCmd1", counter15)) is None
    assert v.last_reason == "out_of_range"
    state8 = (0 << 8) | (8 << 12)  # CtrlStatus.State 8 is not in [0|7]
    assert v.check(codec.frame_id("CtrlStatus"), frame_with_crc(codec, "CtrlStatus", state8)) is None
    assert v.last_reason == "out_of_range"
    assert v.check(tid, None) is None and v.last_reason == "bad_frame_type"

    import can
    ext = can.Message(arbitration_id=tid, data=frames[9][1], is_extended_id=True)
    assert v.check_message(ext) is None and v.last_reason == "bad_frame_type"
    rtr = can.Message(arbitration_id=tid, is_extended_id=False, is_remote_frame=True, dlc=8)
    assert v.check_message(rtr) is None and v.last_reason == "bad_frame_type"
    ok = can.Message(arbitration_id=tid, data=frames[9][1], is_extended_id=False)
    assert v.check_message(ok) == ("TorqueCmd1", (1, 9, 1.0))

    assert v.rejects == {"unknown_id": 1, "wrong_length": 2, "bad_crc": 2, "out_of_range": 3,
                         "repeated_counter": 2, "counter_jump": 1, "bad_frame_type": 3}
    assert v.accepted == 5


def test_counter_wrap_14_to_0_accepted_and_repeat_rejected(codec):
    tx, v = Transmitter(codec), FrameValidator(codec, max_delta=1)
    frames = [tx.frame("EstimateTime", (k, k * 1e-3)) for k in range(40)]
    assert [v.check(*f) is not None for f in frames] == [True] * 40  # wraps 14 -> 0 twice
    assert v.rejects["counter_jump"] == 0 and v.lost == 0
    assert v.check(*frames[-1]) is None and v.last_reason == "repeated_counter"
    assert v.check(*frames[14]) is None  # an old frame with counter 14 after 9: a jump
    v.reset()
    assert v.check(*frames[3]) is not None  # after reset the first frame is accepted


def test_replayed_torque_frame_never_accepted_twice(codec):
    tx, v = Transmitter(codec), FrameValidator(codec)
    fid, data = tx.frame("TorqueCmd3", (1, 1, 50.0))
    assert v.check(fid, data) is not None
    assert all(v.check(fid, data) is None for _ in range(100))
    assert v.rejects["repeated_counter"] == 100


def test_fuzz_garbage_never_raises(codec):
    rng = random.Random(3)
    v = FrameValidator(codec)
    ids = list(codec.by_id) + [0, 0x7FF, 0x123, 0x1FFFFFFF]
    n = 5000
    for _ in range(n):
        fid = rng.choice(ids) if rng.random() < 0.9 else rng.randrange(0x800)
        kind = rng.random()
        if kind < 0.8:
            data = bytes(rng.randrange(256) for _ in range(rng.choice((8, 8, 8, rng.randrange(0, 9)))))
        elif kind < 0.9:
            data = bytearray(rng.randrange(256) for _ in range(8))
        else:
            data = rng.choice([None, 17, "abcdefgh", [1, 2], b"\xff" * 64, memoryview(b"12345678")])
        r = v.check(fid, data)
        assert r is None or (isinstance(r[0], str) and isinstance(r[1], tuple))
    assert v.accepted + sum(v.rejects.values()) == n
    assert v.rejects["bad_crc"] > 2000 and v.rejects["unknown_id"] > 100 and v.rejects["bad_frame_type"] > 100


def test_every_single_bit_error_is_detected(codec):
    tx, rng = Transmitter(codec), random.Random(4)
    for name, spec in codec.messages.items():
        fid, data = tx.frame(name, tuple(s.to_phys(random_raw(rng, s)) for s in spec.signals))
        for bit in range(64):
            bad = (int.from_bytes(data, "little") ^ (1 << bit)).to_bytes(8, "little")
            assert codec.decode(fid, bad) == "bad_crc", (name, bit)


# ----------------------------------------------------------------------------- tick / estimate sets

def test_tick_frames_round_trip_in_si(codec):
    tx, v, ta = Transmitter(codec), FrameValidator(codec), TorqueAssembler(codec)
    torques = (125.0, -124.995, 0.005, -3.14159)
    frames = tx.tick_frames(77, torques, ControllerState.RUNNING, FaultCode.NONE, overruns=300)
    assert [f for f, _ in frames] == [0x100, 0x101, 0x102, 0x103, codec.frame_id("CtrlStatus")]
    out = None
    for fid, data in frames:
        name, values = v.check(fid, data)
        out = ta.feed(name, values) or out
        if name == "CtrlStatus":
            assert CtrlStatus(*values) == (ControllerState.RUNNING, 0, 77, 255)  # overruns saturate
    assert out.tick == 77 and out.enable == (1, 1, 1, 1)
    assert out.torque == pytest.approx(torques, abs=0.0025)
    with pytest.raises(ValueError):
        tx.tick_frames(78, torques[:3], 2)


def test_drive_status_namedtuple_matches_dbc(codec):
    tx, v = Transmitter(codec), FrameValidator(codec)
    ds = DriveStatus(1, 0, 0, 1, 250.0, -12.34, 0, 1, 0, DriveFault.NONE, 200)
    name, values = v.check(*tx.frame("DriveStatus", ds))
    assert DriveStatus(*values) == pytest.approx(ds)


def estimate_frames_of(tx, seq, t):
    return tx.estimate_frames(Estimate(seq, t, 1.0 + seq, -2.0, 0.5, 1.5, -0.1, 0.25))


def test_estimate_round_trip_and_theta_wrap(codec):
    tx, v, asm = Transmitter(codec), FrameValidator(codec), EstimateAssembler(codec)
    est = Estimate(5, 123.456789, 999.9999, -1000.0, 7.0, 1.9, -0.6, -2.2)
    got = [asm.feed(*v.check(f, d)) for f, d in tx.estimate_frames(est)]
    assert got[:3] == [None, None, None]
    e = got[3]
    assert e == asm.latest and e.seq == 5
    assert (e.x, e.y, e.vx, e.vy, e.w) == pytest.approx((999.9999, -1000.0, 1.9, -0.6, -2.2), abs=1e-9)
    assert e.time == pytest.approx(123.456789, abs=1e-9)
    assert e.theta == pytest.approx(7.0 - 2 * math.pi, abs=5e-5)
    for theta in (math.pi, -math.pi, 3 * math.pi, -1e-9):
        tx.estimate_frames(est._replace(theta=theta))  # always within the wire range


def test_estimate_assembler_only_emits_consistent_sets(codec):
    tx, v, asm = Transmitter(codec), FrameValidator(codec), EstimateAssembler(codec)
    frames = {s: estimate_frames_of(tx, s, s * 0.01) for s in range(1, 6)}
    feed = [asm.feed(*v.check(*f)) for f in
            # set 1 complete; set 2 loses EstimateYaw; set 3 interleaved with set 4
            frames[1] + [frames[2][i] for i in (0, 1, 3)]
            + [frames[3][0], frames[4][0], frames[3][1], frames[4][1], frames[3][2], frames[4][2],
               frames[3][3], frames[4][3]]]
    done = [e for e in feed if e is not None]
    assert [e.seq for e in done] == [1, 3, 4]
    for e in done:  # every field from the same set
        assert e.x == pytest.approx(1.0 + e.seq) and e.time == pytest.approx(e.seq * 0.01)
    assert asm.latest.seq == 4
    # the missing frame of set 2 arriving late does not bring back an older estimate
    late = Transmitter(codec).estimate_frames(Estimate(2, 0.02, 3.0, -2.0, 0.5, 1.5, -0.1, 0.25))[2]
    assert asm.feed(*codec.decode(*late)[::2]) is None and asm.latest.seq == 4


def test_estimate_assembler_seq_and_time_wrap(codec):
    tx, asm = Transmitter(codec), EstimateAssembler(codec)
    times = [4294.9, 4294.95, 0.03, 0.08]  # the 32-bit microsecond clock wraps
    out = []
    for k, t in zip(range(254, 258), times):  # seq 254, 255, 0, 1
        for fid, data in tx.estimate_frames(Estimate(k, t, 0, 0, 0, 0, 0, 0)):
            name, _, values = codec.decode(fid, data)
            e = asm.feed(name, values)
        out.append(e)
    assert [e.seq for e in out] == [254, 255, 0, 1]
    assert [e.time for e in out] == pytest.approx([4294.9, 4294.95, 4294.967296 + 0.03, 4294.967296 + 0.08])


def test_estimate_assembler_resyncs_after_sender_restart(codec):
    tx, asm = Transmitter(codec), EstimateAssembler(codec)

    def send(seq):
        r = None
        for fid, data in tx.estimate_frames(Estimate(seq, 1.0, 0, 0, 0, 0, 0, 0)):
            name, _, values = codec.decode(fid, data)
            r = asm.feed(name, values)
        return r

    assert send(200).seq == 200
    assert [send(s) for s in (150, 151)] == [None, None]  # behind 200 (mod 256)
    assert send(152).seq == 152  # third in a row: taken as a restart
    assert send(153).seq == 153 and asm.stale == 3


def test_set_assembler_window_bounds_memory(codec):
    tx, asm = Transmitter(codec), EstimateAssembler(codec, window=4)
    for s in range(100):  # only the first frame of every set: nothing completes
        fid, data = tx.estimate_frames(Estimate(s, 0, 0, 0, 0, 0, 0, 0))[0]
        assert asm.feed(*codec.decode(fid, data)[::2]) is None
    assert len(asm._pending) <= 4 and asm.latest is None


def test_unknown_names_are_ignored_by_assemblers(codec):
    assert EstimateAssembler(codec).feed("CtrlStatus", (2, 0, 1, 0)) is None
    assert TorqueAssembler(codec).feed("EstimateX", (1, 0.0, 0.0)) is None


def test_helpers_refuse_a_dbc_whose_layout_moved(codec):
    moved = Codec([C.MessageSpec(**{**vars(m), "fields": m.fields[::-1]}) if m.name == "CtrlStatus" else m
                   for m in codec.messages.values()])
    with pytest.raises(ValueError, match="DBC layout of CtrlStatus"):
        Transmitter(moved)


# ----------------------------------------------------------------------------- limits from the DBC

def test_limits_are_the_dbc_signals_own(codec, db):
    """Every wrap, modulus and limit the code uses, computed here independently from cantools'
    view of the DBC (signal length, scale, max)."""
    def sig(m, s):
        return db.get_message_by_name(m).get_signal_by_name(s)
    lim = codec.limits
    assert lim.time_wrap == 2 ** sig("EstimateTime", "Time").length * sig("EstimateTime", "Time").scale
    assert lim.estimate_seq_modulo == 2 ** sig("EstimateX", "Seq").length
    assert lim.tick_modulo == 2 ** sig("TorqueCmd1", "Tick").length
    assert lim.tick_echo_modulo == 2 ** sig("DriveStatus", "TickEcho").length
    assert lim.fix_seq_modulo == 2 ** sig("GpsPosition", "FixSeq").length
    assert lim.sensor_seq_modulo == 2 ** sig("GyroYawRate", "SensorSeq").length
    assert lim.overruns_max == sig("CtrlStatus", "Overruns").maximum
    assert lim.sync_period_max == pytest.approx(sig("Sync", "Period").maximum)
    assert lim.hacc_max == pytest.approx(sig("GpsFixInfo", "HAcc").maximum)


def _edited_dbc(tmp_path, *pairs):
    text = DEFAULT_DBC.read_text()
    for old, new in pairs:
        assert text.count(old) >= 1, old
        text = text.replace(old, new)
    p = tmp_path / "edited.dbc"
    p.write_text(text)
    return p


def test_limits_follow_an_edited_dbc(tmp_path):
    """A wider estimate Seq and a narrower Overruns in the DBC change what the sender and the
    assembler do, with no code change."""
    path = _edited_dbc(tmp_path, (" SG_ Seq : 12|8@1+ (1,0) [0|255]", " SG_ Seq : 12|8@1+ (1,0) [0|127]"))
    with pytest.raises(ValueError, match="Seq: not a wrapping signal"):
        Codec.from_dbc(path).limits
    path = _edited_dbc(tmp_path, (" SG_ Overruns : 56|8@1+ (1,0) [0|255]", " SG_ Overruns : 56|8@1+ (1,0) [0|99]"),
                       (" SG_ SensorSeq : 12|12@1+ (1,0) [0|4095]", " SG_ SensorSeq : 12|10@1+ (1,0) [0|1023]"))
    c = Codec.from_dbc(path)
    assert c.limits.overruns_max == 99 and c.limits.sensor_seq_modulo == 1024
    frames = Transmitter(c).tick_frames(7, (0.0,) * 4, ControllerState.RUNNING, overruns=500)
    assert CtrlStatus(*c.decode(*frames[-1])[2]).overruns == 99


def test_a_dbc_the_code_cannot_use_is_refused_at_start_up(tmp_path):
    """Value tables that differ from the code's enums, Ticks of different widths, a counter
    range that is not E2E profile 1's: refused when the codec is built, not on the bus."""
    path = _edited_dbc(tmp_path, ('VAL_ 16 Source 0 "UNKNOWN" 1 "RTCTL"', 'VAL_ 16 Source 0 "UNKNOWN" 1 "CTRL"'))
    with pytest.raises(ValueError, match="EStop.Source"):
        Codec.from_dbc(path)
    path = _edited_dbc(tmp_path, (" SG_ Tick : 24|32@1+ (1,0) [0|4294967295]", " SG_ Tick : 24|16@1+ (1,0) [0|65535]"))
    with pytest.raises(ValueError, match="the Tick differs"):
        Codec.from_dbc(path)
    path = _edited_dbc(tmp_path, ('BO_ 32 Sync: 8 SIM\n SG_ CRC : 0|8@1+ (1,0) [0|255] "" RTCTL,FIRMWARE,ESTIMATOR,SENSORS\n'
                                  ' SG_ Counter : 8|4@1+ (1,0) [0|14]',
                                  'BO_ 32 Sync: 8 SIM\n SG_ CRC : 0|8@1+ (1,0) [0|255] "" RTCTL,FIRMWARE,ESTIMATOR,SENSORS\n'
                                  ' SG_ Counter : 8|4@1+ (1,0) [0|15]'))
    with pytest.raises(ValueError, match="Sync: Counter must range"):
        Codec.from_dbc(path)
