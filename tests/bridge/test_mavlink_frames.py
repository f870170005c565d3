"""bridge/mavlink.py frames and parses plain MAVLink 2 itself: the same bytes as pymavlink's packer
and the same message objects as pymavlink's parser, for every message of the dialect, and the
same counters; anything else (split frames, corruption, unknown ids, signing) still parses."""

from __future__ import annotations

import ast
import random
import re
from pathlib import Path

import pytest

import bridge.mavlink
from bridge.mavlink import (
    MavlinkStream,
    frame_message_id,
    is_set_attitude_target,
    is_signed_frame,
    mavlink,
    message,
    new_mavlink,
    result_name,
)

ROOT = Path(__file__).resolve().parents[2]

INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}


def _value(rng: random.Random, kind: str):
    if kind in ("float", "double"):
        return rng.choice([0.0, rng.uniform(-1e3, 1e3), rng.gauss(0.0, 1e-3)])
    lo, hi = INT_RANGES[kind]
    return rng.choice([0, lo, hi, rng.randint(lo, hi)])


def random_fields(cls, rng: random.Random) -> dict:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    fields = {}
    for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if kind == "char":
            size = max(n, 1)
            text = bytes(rng.randint(33, 126) for _ in range(rng.randint(0, size)))
            fields[name] = text if n else (text[:1] or b"x")
        elif n:
            fields[name] = [_value(rng, kind) for _ in range(n)]
        else:
            fields[name] = _value(rng, kind)
    return fields


def _reference_parse(data: bytes) -> list:
    mav = new_mavlink(200, 191)
    out, m = [], mav.parse_char(data)
    while m is not None:
        out.append(m)
        m = mav.parse_char(b"")
    return out


def _same_message(a, b) -> None:
    assert type(a) is type(b)
    da, db = dict(vars(a)), dict(vars(b))
    assert vars(da.pop("_header")) == vars(db.pop("_header"))
    assert da == db


ALL = sorted(mavlink.mavlink_map.items())


@pytest.mark.parametrize("msg_id,cls", ALL, ids=[c.msgname for _, c in ALL])
def test_every_message_frames_and_parses_as_pymavlink(msg_id, cls):
    rng = random.Random(msg_id)
    fast, ref = MavlinkStream(7, 1), MavlinkStream(7, 1)
    frames = []
    for _ in range(3):
        fields = random_fields(cls, rng)
        got = fast.encode(cls.msgname, fields)
        want = ref.pack(message(cls.msgname, fields))
        assert got == want
        frames.append(want)
    assert (fast.mav.seq, fast.mav.total_packets_sent, fast.mav.total_bytes_sent) == (
        ref.mav.seq, ref.mav.total_packets_sent, ref.mav.total_bytes_sent,
    )  # fmt: skip
    data = b"".join(frames)
    parser = MavlinkStream(200, 191)
    got = parser.parse(data)
    want = _reference_parse(data)
    assert len(got) == len(want) == 3
    for a, b in zip(got, want, strict=True):
        _same_message(a, b)
    assert parser.messages_parsed == 3 and parser.parse_errors == 0
    assert parser.mav.total_packets_received == 3
    assert parser.mav.total_bytes_received == len(data)


def _frames(n: int) -> list[bytes]:
    s = MavlinkStream(3, 1)
    return [
        s.encode("NAMED_VALUE_FLOAT", dict(time_boot_ms=i, name=b"sigma", value=0.5 * i))
        for i in range(n)
    ]


def _pymavlink_only() -> MavlinkStream:
    s = MavlinkStream(200, 191)
    s.mav.callback = object()  # any callback turns the own framing off (pymavlink calls none
    return s  # without callback_args)


def test_split_corrupt_and_unknown_frames_parse_as_with_pymavlink_alone():
    f = _frames(6)
    bad = bytearray(f[4])
    bad[12] ^= 0xFF
    unknown = bytearray(f[0])
    unknown[7:10] = b"\xff\xff\xff"
    reads = [
        f[0] + f[1][:7],  # a frame split across two reads
        f[1][7:] + f[2],
        f[3] + bytes(bad) + f[5],  # a corrupted frame between good ones
        bytes(unknown) + f[1],  # an unknown id
        b"\x00\x01" + f[2],  # junk before a frame
        f[3][:3],  # a header cut short, then the rest
        f[3][3:],
    ]
    fast, ref = MavlinkStream(200, 191), _pymavlink_only()
    for data in reads:
        got, want = fast.parse(data), ref.parse(data)
        assert len(got) == len(want)
        for a, b in zip(got, want, strict=True):
            _same_message(a, b)
    counters = ("parse_errors", "unknown_messages", "messages_parsed", "last_error")
    assert [getattr(fast, c) for c in counters] == [getattr(ref, c) for c in counters]
    assert fast.parse_errors >= 2 and fast.unknown_messages == 1 and fast.messages_parsed == 8
    for c in ("total_packets_received", "total_bytes_received", "total_receive_errors"):
        assert getattr(fast.mav, c) == getattr(ref.mav, c), c


def test_signed_links_use_pymavlink_both_ways():
    key = bytes(range(32))
    a, b = MavlinkStream(1, 1), MavlinkStream(200, 191)
    a.enable_signing(key, 1_000)
    b.enable_signing(key, 1_000)
    data = a.encode("HEARTBEAT", dict(type=1, autopilot=12, base_mode=0, custom_mode=0,
                                      system_status=4, mavlink_version=3))  # fmt: skip
    assert data[2] & mavlink.MAVLINK_IFLAG_SIGNED
    (m,) = b.parse(data)
    assert m.get_type() == "HEARTBEAT" and m.get_signed()
    unsigned = MavlinkStream(1, 1).encode(
        "HEARTBEAT",
        dict(type=1, autopilot=12, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3),
    )
    assert b.parse(unsigned) == [] and b.parse_errors == 1


def test_missing_or_extra_fields_are_refused_as_pymavlink_refuses_them():
    s = MavlinkStream(1, 1)
    with pytest.raises(TypeError):
        s.encode("NAMED_VALUE_FLOAT", dict(time_boot_ms=0, name=b"x"))
    with pytest.raises(TypeError):
        s.encode("NAMED_VALUE_FLOAT", dict(time_boot_ms=0, name=b"x", value=1.0, extra=2))
    # an omitted extension field takes its default, as in pymavlink
    f = dict(time_boot_ms=1, q1=1.0, q2=0.0, q3=0.0, q4=0.0, rollspeed=0.0, pitchspeed=0.0,
             yawspeed=0.0)  # fmt: skip
    assert s.encode("ATTITUDE_QUATERNION", f) == MavlinkStream(1, 1).pack(
        message("ATTITUDE_QUATERNION", f)
    )
    assert s.mav.seq == 1  # one frame packed, none for the refusals


def test_frame_helpers_read_the_header():
    hb = dict(type=1, autopilot=12, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3)
    sp = dict(time_boot_ms=0, target_system=1, target_component=1, type_mask=128,
              q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.0, body_pitch_rate=0.0,
              body_yaw_rate=0.0, thrust=0.5)  # fmt: skip
    plain = MavlinkStream(200, 191)
    signed = MavlinkStream(200, 191)
    signed.enable_signing(bytes(range(32)), 1_000)
    setpoint = plain.encode("SET_ATTITUDE_TARGET", sp)
    assert setpoint[0] == mavlink.PROTOCOL_MARKER_V2
    assert frame_message_id(setpoint) == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET == 82
    assert is_set_attitude_target(setpoint) and not is_signed_frame(setpoint)
    signed_setpoint = signed.encode("SET_ATTITUDE_TARGET", sp)
    assert is_set_attitude_target(signed_setpoint) and is_signed_frame(signed_setpoint)
    heartbeat = plain.encode("HEARTBEAT", hb)
    assert frame_message_id(heartbeat) == 0 and not is_set_attitude_target(heartbeat)
    v1 = bytes([mavlink.PROTOCOL_MARKER_V1]) + setpoint[1:]
    assert frame_message_id(v1) is None and not is_signed_frame(v1)
    for short in (b"", setpoint[:2], setpoint[:9]):
        assert frame_message_id(short) is None and not is_set_attitude_target(short)
    assert not is_signed_frame(signed_setpoint[:2])
    assert result_name(mavlink.MAV_RESULT_DENIED) == "DENIED" and result_name(42) == "42"


# Header bytes, the signed flag and MAV_* numbers come from pymavlink (through this module and
# bridge/codec.py): the modules below name them, they do not type them again.
_NAMING_MODULES = ("bridge/link.py", "bridge/dialects.py", "sitl/faults.py")
_WIRE_NUMBERS = {
    mavlink.PROTOCOL_MARKER_V1,
    mavlink.PROTOCOL_MARKER_V2,
    mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
}


@pytest.mark.parametrize("path", _NAMING_MODULES)
def test_no_hard_coded_wire_numbers(path):
    source = (ROOT / path).read_text()
    assert not re.search(r"\b0x[fF][dDeE]\b", source), f"{path}: a MAVLink header byte"
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and type(node.value) is int:
            assert node.value not in _WIRE_NUMBERS, f"{path}:{node.lineno}: {node.value}"
        if isinstance(node, ast.Assign):
            names = [t.id for t in node.targets if isinstance(t, ast.Name)]
            for name in names:
                if re.match(r"MAV(LINK)?_|PROTOCOL_MARKER", name):
                    assert not isinstance(node.value, ast.Constant), (
                        f"{path}:{node.lineno}: {name} typed as a number, not pymavlink's"
                    )
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitAnd):
            for side in (node.left, node.right):
                assert not (isinstance(side, ast.Constant) and side.value == 0x01), (
                    f"{path}:{node.lineno}: a flag bit typed as a number"
                )


def test_each_kind_of_argument_picker_is_exercised():
    """The decode's shortcuts (the unpacked tuple itself; a reordering of it) and its general
    rule (arrays, char fields) all serve messages of the dialect, so the comparison with
    pymavlink above covers each; and every shortcut gives what the general rule gives."""
    import operator

    from bridge.mavlink import _argument_picker, _decoder, message_id

    kinds = {}
    for name in ("GLOBAL_POSITION_INT", "HEARTBEAT", "ATTITUDE_QUATERNION", "STATUSTEXT"):
        picker = _decoder(message_id(name))[3]
        kinds[name] = picker if picker is tuple else type(picker)
    assert kinds["GLOBAL_POSITION_INT"] is tuple
    assert kinds["HEARTBEAT"] is operator.itemgetter
    assert kinds["ATTITUDE_QUATERNION"] is kinds["STATUSTEXT"] is type(lambda: 0)
    for _, cls in ALL:
        zero = cls.unpacker.unpack(bytes(cls.unpacker.size))
        t = tuple(v if isinstance(v, bytes) else i for i, v in enumerate(zero))
        order, lens = cls.orders, cls.lengths
        want = []
        for i in range(len(order)):  # pymavlink's decode, spelled out
            tip, n = sum(lens[: order[i]]), lens[order[i]]
            v = t[tip]
            want.append(v.rstrip(b"\x00") if isinstance(v, bytes) else
                        (v if n == 1 else list(t[tip : tip + n])))  # fmt: skip
        assert list(_argument_picker(cls, zero)(t)) == want, cls.msgname


def test_the_fast_paths_agree_with_the_installed_pymavlink():
    """bridge/mavlink.py writes pymavlink's private message fields and parser state itself; on a
    pymavlink that changed them this fails, naming what changed (then check _parse_frames against
    pymavlink's MAVLink.decode and widen PYMAVLINK_CHECKED and pyproject.toml's pin)."""
    from importlib.metadata import version

    why = bridge.mavlink.self_check()
    assert why == "", f"pymavlink {version('pymavlink')}: {why}"
    assert bridge.mavlink._FAST.encode and bridge.mavlink._FAST.parse


def test_a_pymavlink_the_fast_parser_does_not_know_gets_pymavlinks_own_paths(monkeypatch, caplog):
    """A private field the fast parser would write but pymavlink's messages lack turns both fast
    paths off at the check, with a warning naming it; every message still parses and frames as
    pymavlink's own code does."""
    monkeypatch.setattr(bridge.mavlink, "MESSAGE_FIELDS", (*bridge.mavlink.MESSAGE_FIELDS, "_gone"))
    try:
        why = bridge.mavlink.self_check()
        assert "_gone" in why and "_gone" in caplog.text
        assert not bridge.mavlink._FAST.parse
        rng = random.Random(1)
        for _, cls in ALL[:40]:
            fields = random_fields(cls, rng)
            got = MavlinkStream(7, 1).encode(cls.msgname, fields)
            assert got == MavlinkStream(7, 1).pack(message(cls.msgname, fields))
            parser = MavlinkStream(200, 191)
            (a,) = parser.parse(got)
            (b,) = _reference_parse(got)
            _same_message(a, b)
    finally:
        monkeypatch.undo()
        assert bridge.mavlink.self_check() == ""
