"""controllers.Datagram: the typed, versioned message the agents exchange (Algorithm 2 line 5)
and its byte layout: round trips, immutability, and every kind of bad input refused with a
reason."""

from __future__ import annotations

import copy
import pickle
import struct

import numpy as np
import pytest

from controllers import Datagram, DatagramError
from controllers.cooperation._core import IDENTITY6
from controllers.cooperation.datagram import HEADER, MAX_SIZE, VERSION


def sample(k: int = 1, *, identity: bool = False, seed: int = 0, wrench: bool = True,
           m: int | None = None, response: bool = False) -> Datagram:
    g = np.random.default_rng(seed)
    H = IDENTITY6 if identity else np.diag([1.0, 1, 1, 1, 1, 0])
    arm = None if k == 0 else (g.normal(size=(k, 6)), g.normal(size=k))
    damp = None if m is None else (g.normal(size=(m, 6)), g.normal(size=m))
    resp = (g.normal(size=k), float(g.uniform())) if response else None
    return Datagram("youbot_b", 41, 40, 0.4, g.normal(size=6), H, -0.3, g.normal(size=6),
                    True, arm, g.normal(size=6) if wrench else None, damp, resp)


@pytest.mark.parametrize("k", [0, 1, 3, 6])
@pytest.mark.parametrize("identity", [True, False])
@pytest.mark.parametrize("wrench", [True, False])
@pytest.mark.parametrize("m", [None, 0, 2, 5])
@pytest.mark.parametrize("response", [False, True])
def test_bytes_round_trip_is_exact(k, identity, wrench, m, response):
    if response and not k:
        pytest.skip("a base response needs arm-constraint rows (tested below)")
    d = sample(k, identity=identity, wrench=wrench, m=m, response=response)
    b = d.to_bytes()
    assert len(b) == HEADER + 56 * (k + (m or 0)) + (8 * (k + 1) if response else 0)
    e = Datagram.from_bytes(b)
    for name in ("sender", "seq", "cycle", "send_time", "log_correction", "cooperating",
                 "motion_space_is_identity", "has_wrench_request"):
        assert getattr(e, name) == getattr(d, name), name
    for name in ("xdot", "motion_space", "wrench_request"):
        np.testing.assert_array_equal(getattr(e, name), getattr(d, name))
    if k:
        for x, y in zip(e.arm_constraint, d.arm_constraint, strict=True):
            np.testing.assert_array_equal(x, y)
    else:
        assert e.arm_constraint is None
    if wrench:
        np.testing.assert_array_equal(e.wrench, d.wrench)
    else:
        assert e.wrench is None and d.wrench is None
    if m is None:
        assert e.arm_damping is None
    else:  # sent with no rows (no weak direction) is not the same as not sent
        assert e.arm_damping[0].shape == (m, 6)
        for x, y in zip(e.arm_damping, d.arm_damping, strict=True):
            np.testing.assert_array_equal(x, y)
    if response:
        np.testing.assert_array_equal(e.base_response[0], d.base_response[0])
        assert e.base_response[1] == d.base_response[1]
    else:
        assert e.base_response is None
    assert e.to_bytes() == b
    assert (e.motion_space is IDENTITY6) == identity


def test_the_layout_is_the_documented_one():
    d = sample(1)
    b = d.to_bytes()
    assert b[:2] == b"CM" and b[2] == VERSION
    assert b[4:20].rstrip(b"\0") == b"youbot_b"
    assert struct.unpack_from("<II", b, 20) == (41, 40)
    assert struct.unpack_from("<d", b, 28)[0] == 0.4
    assert struct.unpack_from("<d", b, 36)[0] == -0.3
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 6, 44), d.xdot)
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 6, 92), d.wrench_request)
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 36, 140).reshape(6, 6), d.motion_space)
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 6, 428), d.wrench)
    assert b[3] == 1 | 4  # cooperating, a wrench reading
    assert b[476] == 1 and b[477] == 0 and HEADER == 478
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 6, 478), d.arm_constraint[0][0])
    d = sample(1, m=2)
    b = d.to_bytes()
    assert b[3] == 1 | 4 | 8 and b[477] == 2  # + arm damping rows
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 12, 478 + 56).reshape(2, 6),
                                  d.arm_damping[0])
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 2, 478 + 56 + 96), d.arm_damping[1])


def test_a_fault_stop_travels_in_bit_5_and_only_from_a_stopped_sender():
    d = sample(1)
    assert not d.fault_stop and not Datagram.from_bytes(d.to_bytes()).fault_stop
    g = np.random.default_rng(0)
    f = Datagram("youbot_b", 41, 40, 0.4, g.normal(size=6), IDENTITY6, cooperating=False,
                 fault_stop=True)
    b = f.to_bytes()
    assert b[3] == 2 | 32  # identity, fault stop (not cooperating)
    e = Datagram.from_bytes(b)
    assert e.fault_stop and not e.cooperating and e.to_bytes() == b
    assert pickle.loads(pickle.dumps(f)).fault_stop
    with pytest.raises(ValueError, match="fault_stop"):
        Datagram("youbot_b", 41, 40, 0.4, np.zeros(6), IDENTITY6, fault_stop=True)
    lying = bytearray(b)
    lying[3] |= 1  # cooperating and a fault stop
    with pytest.raises(DatagramError, match="fault stop") as info:
        Datagram.from_bytes(bytes(lying))
    assert info.value.reason == "malformed"


def test_arm_damping_rows_are_checked():
    b = bytearray(sample(1, m=2).to_bytes())
    b[3] &= ~8  # rows without the flag
    with pytest.raises(DatagramError, match="without the damping flag") as e:
        Datagram.from_bytes(bytes(b))
    assert e.value.reason == "malformed"
    b = bytearray(sample(1, m=2).to_bytes())
    b[477] = 6
    with pytest.raises(DatagramError, match="6 arm damping rows, at most 5"):
        Datagram.from_bytes(bytes(b))
    with pytest.raises(ValueError, match="arm_damping: S must have 0..5 rows"):
        Datagram("youbot_a", 1, 1, 0.0, np.zeros(6), IDENTITY6, arm_damping=(np.zeros((6, 6)),
                                                                            np.zeros(6)))
    with pytest.raises(ValueError, match="arm_damping: expected None or a pair"):
        Datagram("youbot_a", 1, 1, 0.0, np.zeros(6), IDENTITY6, arm_damping=np.zeros(6))


def test_the_base_response_follows_the_damping_rows_and_is_checked():
    d = sample(2, m=1, response=True)
    b = d.to_bytes()
    assert b[3] == 1 | 4 | 8 | 16
    o = HEADER + 56 * 3
    np.testing.assert_array_equal(np.frombuffer(b, "<f8", 2, o), d.base_response[0])
    assert struct.unpack_from("<d", b, o + 16)[0] == d.base_response[1] and len(b) == o + 24
    hidden = bytearray(b)
    hidden[3] &= ~16  # the values in the bytes, the flag cleared
    with pytest.raises(DatagramError, match="2 arm-constraint and 1 arm damping rows") as e:
        Datagram.from_bytes(bytes(hidden))
    assert e.value.reason == "malformed"
    orphan = bytearray(sample(0).to_bytes())
    orphan[3] |= 16
    with pytest.raises(DatagramError, match="base response without an arm constraint"):
        Datagram.from_bytes(bytes(orphan) + bytes(8))
    wild = bytearray(b)
    wild[-8:] = struct.pack("<d", 1.5)  # a response beyond the model's [0, 1]
    with pytest.raises(DatagramError, match=r"L must lie in \[0, 1\]"):
        Datagram.from_bytes(bytes(wild))
    arm = (np.ones((1, 6)), np.zeros(1))
    for resp, match in [((np.zeros(1), 0.2), "needs an arm_constraint"),
                        ((np.zeros(2), 0.2), "base_response c_u"),
                        ((np.zeros(1), float("nan")), r"\[0, 1\]"),
                        ((np.zeros(1), -0.1), r"\[0, 1\]"),
                        (np.zeros(3), "expected None or a pair"),
                        (([np.inf], 0.2), "NaN or inf")]:
        with pytest.raises(ValueError, match=match):
            Datagram("youbot_a", 1, 1, 0.0, np.zeros(6), IDENTITY6,
                     arm_constraint=None if match.startswith("needs") else arm,
                     base_response=resp)


def test_a_message_cannot_change_in_flight():
    xdot = np.zeros(6)
    d = Datagram("youbot_a", 1, 1, 0.0, xdot, IDENTITY6)
    xdot[:] = 5.0  # the sender reuses its buffer
    np.testing.assert_array_equal(d.xdot, 0.0)
    with pytest.raises(ValueError):
        d.xdot[0] = 1.0  # read-only
    with pytest.raises(AttributeError, match="immutable"):
        d.seq = 7
    for clone in (copy.deepcopy(d), pickle.loads(pickle.dumps(d))):
        assert clone.to_bytes() == d.to_bytes()


@pytest.mark.parametrize("kwargs,match", [
    ({"sender": ""}, "sender"), ({"sender": "x" * 17}, "sender"), ({"sender": "jürgen"},
                                                                   "sender"),
    ({"seq": -1}, "seq"), ({"seq": 2**32}, "seq"), ({"seq": 1.5}, "seq"), ({"cycle": True},
                                                                          "cycle"),
    ({"xdot": np.zeros(5)}, "xdot"), ({"xdot": [0, 0, np.nan, 0, 0, 0]}, "NaN"),
    ({"motion_space": np.eye(5)}, "motion_space"), ({"send_time": float("inf")}, "NaN"),
    ({"arm_constraint": (np.zeros((7, 6)), np.zeros(7))}, "arm_constraint"),
    ({"arm_constraint": (np.zeros((1, 6)), np.zeros(2))}, "arm_constraint"),
    ({"arm_constraint": np.zeros(6)}, "arm_constraint"),
    ({"wrench": np.zeros(3)}, "wrench"), ({"wrench": [0, 0, 0, 0, np.inf, 0]}, "NaN"),
])
def test_bad_fields_are_refused_by_name(kwargs, match):
    args = dict(sender="youbot_a", seq=1, cycle=1, send_time=0.0, xdot=np.zeros(6),
                motion_space=IDENTITY6)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        Datagram(**args)


def test_corrupt_bytes_are_refused_with_a_reason():
    b = bytearray(sample(1).to_bytes())
    cases = {
        "truncated": bytes(b[:HEADER - 1]),
        "oversized": bytes(b) + b"\0" * (MAX_SIZE - len(b) + 1),
        "magic": b"XY" + bytes(b[2:]),
        "version": bytes(b[:2]) + bytes([VERSION + 1]) + bytes(b[3:]),
    }
    bad_flags = bytearray(b)
    bad_flags[3] |= 0x80
    cases["malformed"] = bytes(bad_flags)
    for reason, data in cases.items():
        with pytest.raises(DatagramError) as info:
            Datagram.from_bytes(data)
        assert info.value.reason == reason, reason
    # the arm rows announced but missing; too many rows; a NaN; a lying identity flag
    short = bytes(b[:-8])
    with pytest.raises(DatagramError, match="truncated"):
        Datagram.from_bytes(short)
    many = bytearray(b)
    many[476] = 7
    with pytest.raises(DatagramError, match="rows"):
        Datagram.from_bytes(bytes(many))
    nan = bytearray(b)
    nan[44:52] = struct.pack("<d", float("nan"))
    with pytest.raises(DatagramError, match="NaN"):
        Datagram.from_bytes(bytes(nan))
    liar = bytearray(b)
    liar[3] |= 2  # "H is the identity", but it is not
    with pytest.raises(DatagramError, match="identity"):
        Datagram.from_bytes(bytes(liar))
    noname = bytearray(b)
    noname[4:20] = b"\0" * 16
    with pytest.raises(DatagramError, match="name"):
        Datagram.from_bytes(bytes(noname))
    hidden = bytearray(b)
    hidden[3] &= ~4  # a wrench in the bytes but no flag for it
    with pytest.raises(DatagramError, match="wrench"):
        Datagram.from_bytes(bytes(hidden))


def test_random_bytes_and_mutations_never_decode_silently_wrong():
    """Fuzz: random bytes and one-byte mutations of a valid datagram either decode to a valid
    datagram (a mutation inside a float) or raise DatagramError; nothing else escapes."""
    g = np.random.default_rng(9)
    valid = sample(2, m=1, response=True).to_bytes()
    for _ in range(2000):
        if g.random() < 0.3:
            data = g.bytes(int(g.integers(0, MAX_SIZE + 20)))
        else:
            m = bytearray(valid)
            for _ in range(int(g.integers(1, 4))):
                m[int(g.integers(0, len(m)))] = int(g.integers(0, 256))
            data = bytes(m[: int(g.integers(len(m) - 3, len(m) + 1))])
        try:
            d = Datagram.from_bytes(data)
        except DatagramError as exc:
            assert exc.reason in ("truncated", "oversized", "magic", "version", "malformed")
            continue
        assert np.isfinite(d.payload).all()
        assert d.to_bytes() == data
