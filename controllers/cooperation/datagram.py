"""What one agent sends the others every control cycle (Algorithm 2 line 5), as a typed,
versioned message with one encoder and one decoder.

The paper's agents exchange ``(xdot_t,i, H_i)`` over UDP at 100 Hz, using only the latest
packet and stopping the cooperation on a time-out (section 4). :class:`Datagram` carries that
pair plus what the decentralized extensions need, each field named:

=====================  ==========  =============================================================
field                  type        meaning
=====================  ==========  =============================================================
``sender``             str         the sending agent's name (ASCII, at most 16 bytes)
``seq``                int         the sender's sequence number (1, 2, ...; uint32): receivers
                                   keep the highest one and drop older ones (replays, reordering)
``cycle``              int         the sender's control-cycle count (uint32) at sending
``send_time``          float       the sender's clock [s] (informative: no shared clock)
``xdot``               (6,)        the non-cooperative tool twist ``xdot_t,i = J_t,i ydot_i``
                                   (eq. 16), world frame, of the object frame [m/s, rad/s]
``motion_space``       (6, 6)      ``H_i = J_t,i J_t,i^#`` (eq. 9)
``log_correction``     float       ``c_i``: every agent weights agent i with ``mu_i exp(c_i)``
                                   (eq. 19 with a learned or configured correction)
``wrench_request``     (6,)        ``xw_i``, the internal-wrench request of eq. 20 [m/s, rad/s]
``cooperating``        bool        False once the sender has stopped cooperating: a stop
                                   propagates to every agent that still hears it
``fault_stop``         bool        True once the sender has stopped because a robot failed (its
                                   own fault monitor, or a peer's ``fault_stop`` it heard):
                                   receivers stop at once, without the graceful stop's ramp
                                   (``ControllerConfig.stop_ramp``); only with ``cooperating``
                                   False
``arm_constraint``     None or     ``(N_i (k, 6), c_i (k,))``: the tool twists the sender's arm
                       pair        can produce this cycle (``N_i x = c_i``), for the arm
                                   agreement (:mod:`~controllers.cooperation.arm_agreement`)
``arm_damping``        None or     ``(S_i (m, 6), d_i (m,))``: the cost ``||S_i x - d_i||^2``
                       pair        the sender's arm puts on a tool twist (its weak directions,
                                   m <= 5), for the arm agreement with shared damping
                                   (:func:`~controllers.cooperation.arm_agreement.arm_damping`);
                                   with the joint-stop cost instead (``ControllerConfig.
                                   joint_stop_cost``), one row per joint near its stop
                                   (:func:`~controllers.cooperation.arm_agreement.
                                   arm_joint_stops`), None without one. The team shares one
                                   configuration, which says how to read them
``base_response``      None or     ``(c_u,i (k,), L_i)``: the arm constraint's offset for the
                       pair        base set-point the sender commanded last, and its base's
                                   estimated per-cycle response in [0, 1], for the arm agreement
                                   over a delayed link (:mod:`~controllers.cooperation.
                                   base_response`); only with an arm constraint
``wrench``             None or     the sender's wrist force/torque reading ``[f; tau]``: what
                       (6,)        its gripper applies to the object [N, N m], world frame;
                                   None without a sensor (the internal-force regulation,
                                   :mod:`~controllers.cooperation.force`)
=====================  ==========  =============================================================

Adding a field: add it here with a default, to :meth:`Datagram.to_bytes` and
:meth:`Datagram.from_bytes` (this module only), and bump :data:`VERSION`.

Byte layout, version 5 (little-endian; :data:`HEADER` is the fixed part)::

    offset  size  field
    0       2     magic b"CM"
    2       1     version (5)
    3       1     flags: bit 0 cooperating, bit 1 motion_space is exactly the identity,
                  bit 2 a wrench reading is present, bit 3 arm damping rows are present,
                  bit 4 the base response is present, bit 5 fault_stop
    4       16    sender, ASCII, NUL-padded
    20      4     seq (uint32)
    24      4     cycle (uint32)
    28      8     send_time (float64)
    36      8     log_correction (float64)
    44      48    xdot (6 float64)
    92      48    wrench_request (6 float64)
    140     288   motion_space (36 float64, row-major)
    428     48    wrench (6 float64; zeros when bit 2 is clear)
    476     1     k, rows of the arm constraint (0: none, at most 6)
    477     1     m, arm damping rows (at most 5; 0 unless bit 3 is set, and it may be 0 then)
    478     56 k  N (k x 6 float64, row-major), then c (k float64)
    ...     56 m  S (m x 6 float64, row-major), then d (m float64)
    ...     8 k+8 c_u (k float64), then L (float64), when bit 4 is set (then k >= 1)

Version 1 had no wrench (a 429-byte header), version 2 no arm damping (a 477-byte header),
version 3 no base response, version 4 no fault_stop (the same layout, bit 5 unknown); this
decoder reads version 5 only and says so.

Decoding checks everything (length, magic, version, flags, name, k, finiteness, the identity
flag) and raises :class:`DatagramError` with a ``reason`` (for counting what was dropped).
"""

from __future__ import annotations

import math
import struct

import numpy as np
from numba import njit

from controllers.cooperation._core import IDENTITY6

__all__ = ["HEADER", "MAX_SIZE", "VERSION", "Datagram", "DatagramError"]

MAGIC = b"CM"
VERSION = 5
NAME_BYTES = 16
_IDS = struct.Struct("<2sBB16sII")  # magic, version, flags, sender, seq, cycle
# send_time, log_correction, xdot (6), wrench_request (6), motion_space (36), wrench (6)
_FLOATS = 56
_K_AT = _IDS.size + 8 * _FLOATS
HEADER = _K_AT + 2
"""Size of the fixed part (478 bytes); the arm constraint and the arm damping add 56 bytes per
row, the base response 8 per arm-constraint row and 8."""
MAX_ROWS = 6
MAX_DAMPING_ROWS = 5
MAX_SIZE = HEADER + 56 * (MAX_ROWS + MAX_DAMPING_ROWS) + 8 * (MAX_ROWS + 1)
_FLAG_COOPERATING = 1
_FLAG_IDENTITY = 2
_FLAG_WRENCH = 4
_FLAG_DAMPING = 8
_FLAG_RESPONSE = 16
_FLAG_FAULT_STOP = 32
_KNOWN_FLAGS = _FLAG_COOPERATING | _FLAG_IDENTITY | _FLAG_WRENCH | _FLAG_DAMPING | \
    _FLAG_RESPONSE | _FLAG_FAULT_STOP
_U32 = 2**32


class DatagramError(ValueError):
    """A datagram that cannot be decoded or is inconsistent; ``reason`` is one of
    ``"truncated"``, ``"oversized"``, ``"magic"``, ``"version"``, ``"malformed"``."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"datagram {reason}: {message}")
        self.reason = reason


_F64 = np.dtype(np.float64)
_ZEROS6 = np.zeros(6)
_ZEROS6.setflags(write=False)
_NO_ROWS = np.zeros((0, 6))
_NO_C = np.zeros(0)


@njit(cache=True)
def _fill_payload(out, send_time, log_correction, xdot, xw, H, wrench, N, c, S, d, cu, L):
    """Write ``[send_time, log_correction, xdot, xw, H (row-major), wrench, N (row-major), c,
    S (row-major), d, cu, L]`` into ``out`` (``cu``, ``L``: both empty or k and 1 entries);
    returns (every entry finite, xw not all zero)."""
    out[0] = send_time
    out[1] = log_correction
    any_xw = False
    for i in range(6):
        out[2 + i] = xdot[i]
        out[8 + i] = xw[i]
        any_xw = any_xw or xw[i] != 0.0
        out[50 + i] = wrench[i]
        for j in range(6):
            out[14 + 6 * i + j] = H[i, j]
    k = N.shape[0]
    for r in range(k):
        for j in range(6):
            out[56 + 6 * r + j] = N[r, j]
        out[56 + 6 * k + r] = c[r]
    m = S.shape[0]
    o = 56 + 7 * k
    for r in range(m):
        for j in range(6):
            out[o + 6 * r + j] = S[r, j]
        out[o + 6 * m + r] = d[r]
    o += 7 * m
    for r in range(cu.shape[0]):
        out[o + r] = cu[r]
    for r in range(L.shape[0]):
        out[o + cu.shape[0] + r] = L[r]
    for v in out:
        if not math.isfinite(v):
            return False, any_xw
    return True, any_xw


def _as_shaped(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    a = value if type(value) is np.ndarray and value.dtype is _F64 else \
        np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"Datagram.{name}: expected shape {shape}, got {a.shape}")
    return a


def _row_pair(field: str, names: tuple[str, str], value, fewest: int, most: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """``(A (k, 6), b (k,))`` of a rows field (``arm_constraint``, ``arm_damping``), ``fewest
    <= k <= most``; None gives no rows."""
    if value is None:
        return _NO_ROWS, _NO_C
    try:
        A, b = value
    except (TypeError, ValueError):
        raise ValueError(f"Datagram.{field}: expected None or a pair ({names[0]}, {names[1]})") \
            from None
    k = np.shape(A)[0] if np.ndim(A) == 2 else -1
    if not fewest <= k <= most:
        raise ValueError(f"Datagram.{field}: {names[0]} must have {fewest}..{most} rows of 6, "
                         f"got shape {np.shape(A)}")
    return (_as_shaped(f"{field} {names[0]}", A, (k, 6)),
            _as_shaped(f"{field} {names[1]}", b, (k,)))


_NO_RESPONSE = (_NO_C, _NO_C)


def _base_response(value, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(c_u (k,), [L])`` of the ``base_response`` field (empty arrays for None), checked
    against the arm constraint's ``k`` rows."""
    if value is None:
        return _NO_RESPONSE
    if not k:
        raise ValueError("Datagram.base_response: needs an arm_constraint (it predicts its "
                         "offsets)")
    try:
        cu, L = value
        L = float(L)
    except (TypeError, ValueError):
        raise ValueError("Datagram.base_response: expected None or a pair (c_u, L) with a "
                         "number L") from None
    if not 0.0 <= L <= 1.0:  # NaN fails too
        raise ValueError(f"Datagram.base_response: L must lie in [0, 1], got {L!r}")
    return _as_shaped("base_response c_u", cu, (k,)), np.array([L])


_VALID_NAMES: set[str] = set()  # sender names already checked (a team has a few)


def _check_name(name) -> str:
    if name in _VALID_NAMES:
        return name
    if not isinstance(name, str) or not name or not name.isascii() \
            or len(name) > NAME_BYTES or "\0" in name:
        raise ValueError(f"Datagram.sender: a non-empty ASCII name of at most {NAME_BYTES} "
                         f"characters, got {name!r}")
    _VALID_NAMES.add(name)
    return name


def _check_u32(key: str, v) -> int:
    if type(v) is not int and (not isinstance(v, int | np.integer) or isinstance(v, bool)):
        raise ValueError(f"Datagram.{key}: an integer in [0, 2^32), got {v!r}")
    v = int(v)
    if not 0 <= v < _U32:
        raise ValueError(f"Datagram.{key}: an integer in [0, 2^32), got {v!r}")
    return v


class Datagram:
    """One agent's message of one control cycle (module docstring). Its numbers live in one
    read-only float64 array (the byte layout's float block) that the array attributes view, so
    neither the sender nor a receiver can change a message in flight; the object itself is
    immutable.

    Derived attributes: ``motion_space_is_identity`` (``H_i = I`` exactly: eq. 18 changes
    nothing) and ``has_wrench_request`` (``wrench_request`` is not all zero: eq. 20 needs the
    projection).
    """

    __slots__ = ("sender", "seq", "cycle", "send_time", "xdot", "motion_space",
                 "log_correction", "wrench_request", "cooperating", "arm_constraint", "wrench",
                 "arm_damping", "base_response", "fault_stop", "motion_space_is_identity",
                 "has_wrench_request", "_payload")

    def __init__(self, sender: str, seq: int, cycle: int, send_time: float, xdot, motion_space,
                 log_correction: float = 0.0, wrench_request=None, cooperating: bool = True,
                 arm_constraint: tuple | None = None, wrench=None,
                 arm_damping: tuple | None = None, base_response: tuple | None = None,
                 fault_stop: bool = False) -> None:
        put = object.__setattr__
        put(self, "sender", _check_name(sender))
        put(self, "seq", _check_u32("seq", seq))
        put(self, "cycle", _check_u32("cycle", cycle))
        xdot = _as_shaped("xdot", xdot, (6,))
        H = _as_shaped("motion_space", motion_space, (6, 6))
        xw = _ZEROS6 if wrench_request is None else _as_shaped("wrench_request",
                                                                wrench_request, (6,))
        w = _ZEROS6 if wrench is None else _as_shaped("wrench", wrench, (6,))
        N, c = _row_pair("arm_constraint", ("N", "c"), arm_constraint, 1, MAX_ROWS)
        S, d = _row_pair("arm_damping", ("S", "d"), arm_damping, 0, MAX_DAMPING_ROWS)
        k, m = N.shape[0], S.shape[0]
        cu, L = _base_response(base_response, k)
        payload = np.empty(_FLOATS + 7 * (k + m) + cu.shape[0] + L.shape[0])
        try:
            finite, any_xw = _fill_payload(payload, float(send_time), float(log_correction),
                                           xdot, xw, H, w, N, c, S, d, cu, L)
        except TypeError:  # e.g. an integer array: convert once and retry
            finite, any_xw = _fill_payload(payload, float(send_time), float(log_correction),
                                           *(np.ascontiguousarray(v, dtype=np.float64)
                                             for v in (xdot, xw, H, w, N, c, S, d, cu, L)))
        if not finite:
            raise ValueError("Datagram: a field contains NaN or inf")
        payload.setflags(write=False)
        put(self, "_payload", payload)
        put(self, "send_time", float(payload[0]))
        put(self, "log_correction", float(payload[1]))
        put(self, "xdot", payload[2:8])
        put(self, "wrench_request", payload[8:14] if any_xw else _ZEROS6)
        put(self, "has_wrench_request", any_xw)
        identity = H is IDENTITY6 or bool(np.array_equal(H, IDENTITY6))
        put(self, "motion_space", IDENTITY6 if identity else payload[14:50].reshape(6, 6))
        put(self, "motion_space_is_identity", identity)
        put(self, "cooperating", bool(cooperating))
        if fault_stop and cooperating:
            raise ValueError("Datagram.fault_stop: only a sender that stopped cooperating "
                             "(cooperating False) can have stopped on a fault")
        put(self, "fault_stop", bool(fault_stop))
        put(self, "wrench", None if wrench is None else payload[50:56])
        put(self, "arm_constraint", None if not k else (
            payload[56:56 + 6 * k].reshape(k, 6), payload[56 + 6 * k:56 + 7 * k]))
        o = 56 + 7 * k
        put(self, "arm_damping", None if arm_damping is None else (
            payload[o:o + 6 * m].reshape(m, 6), payload[o + 6 * m:o + 7 * m]))
        o += 7 * m
        put(self, "base_response", None if base_response is None else (
            payload[o:o + k], float(payload[o + k])))

    def __setattr__(self, name, value):
        raise AttributeError(f"Datagram is immutable: cannot set {name!r}")

    def __delattr__(self, name):
        raise AttributeError(f"Datagram is immutable: cannot delete {name!r}")

    def __reduce__(self):
        return (Datagram, (self.sender, self.seq, self.cycle, self.send_time, self.xdot,
                           self.motion_space, self.log_correction, self.wrench_request,
                           self.cooperating, self.arm_constraint, self.wrench,
                           self.arm_damping, self.base_response, self.fault_stop))

    @property
    def payload(self) -> np.ndarray:
        """All numbers of the message in one read-only array, in the byte layout's order."""
        return self._payload

    # ------------------------------------------------------------------------- bytes
    def to_bytes(self) -> bytes:
        """The version-5 byte layout (module docstring)."""
        flags = (_FLAG_COOPERATING if self.cooperating else 0) | (
            _FLAG_IDENTITY if self.motion_space_is_identity else 0) | (
            _FLAG_WRENCH if self.wrench is not None else 0) | (
            _FLAG_DAMPING if self.arm_damping is not None else 0) | (
            _FLAG_RESPONSE if self.base_response is not None else 0) | (
            _FLAG_FAULT_STOP if self.fault_stop else 0)
        arm, damp = self.arm_constraint, self.arm_damping
        k = 0 if arm is None else arm[0].shape[0]
        m = 0 if damp is None else damp[0].shape[0]
        p = self._payload.astype("<f8", copy=False)
        return b"".join((_IDS.pack(MAGIC, VERSION, flags, self.sender.encode("ascii"),
                                   self.seq, self.cycle), p[:_FLOATS].tobytes(), bytes((k, m)),
                         p[_FLOATS:].tobytes()))

    @classmethod
    def from_bytes(cls, data: bytes | bytearray | memoryview) -> Datagram:
        """Decode :meth:`to_bytes`'s layout; :class:`DatagramError` (a ValueError) names what
        was wrong (its ``reason``: truncated, oversized, magic, version, malformed)."""
        buf = bytes(data)
        size = len(buf)
        if size < HEADER:
            raise DatagramError("truncated", f"{size} bytes, the header alone has {HEADER}")
        if size > MAX_SIZE:
            raise DatagramError("oversized", f"{size} bytes, at most {MAX_SIZE}")
        magic, version, flags, raw_name, seq, cycle = _IDS.unpack_from(buf)
        if magic != MAGIC:
            raise DatagramError("magic", f"starts with {magic!r}, expected {MAGIC!r}")
        if version != VERSION:
            raise DatagramError("version", f"version {version}, this decoder reads {VERSION}")
        if flags & ~_KNOWN_FLAGS:
            raise DatagramError("malformed", f"unknown flag bits {flags:#04x}")
        if flags & _FLAG_FAULT_STOP and flags & _FLAG_COOPERATING:
            raise DatagramError("malformed", "a fault stop from a sender that cooperates")
        k, m = buf[_K_AT], buf[_K_AT + 1]
        if k > MAX_ROWS:
            raise DatagramError("malformed", f"{k} arm-constraint rows, at most {MAX_ROWS}")
        if m > MAX_DAMPING_ROWS:
            raise DatagramError("malformed", f"{m} arm damping rows, at most {MAX_DAMPING_ROWS}")
        if m and not flags & _FLAG_DAMPING:
            raise DatagramError("malformed", f"{m} arm damping rows without the damping flag")
        response = bool(flags & _FLAG_RESPONSE)
        if response and not k:
            raise DatagramError("malformed", "a base response without an arm constraint")
        want = HEADER + 56 * (k + m) + (8 * (k + 1) if response else 0)
        if size != want:
            raise DatagramError("truncated" if size < want else "malformed",
                                f"{size} bytes, {want} for {k} arm-constraint and {m} arm "
                                f"damping rows" + (" and a base response" if response else ""))
        name = raw_name.rstrip(b"\0")
        if not name or b"\0" in name or not name.isascii():
            raise DatagramError("malformed", f"sender name {raw_name!r}")
        f = np.frombuffer(buf, dtype="<f8", count=_FLOATS, offset=_IDS.size)
        H = f[14:50].reshape(6, 6)
        identity = bool(np.array_equal(H, IDENTITY6))
        if bool(flags & _FLAG_IDENTITY) != identity:
            raise DatagramError("malformed", "the identity flag disagrees with H")
        arm = damp = resp = None
        tail = np.frombuffer(buf, dtype="<f8", offset=HEADER)
        if k:
            arm = (tail[:6 * k].reshape(k, 6), tail[6 * k:7 * k])
        if flags & _FLAG_DAMPING:
            damp = (tail[7 * k:7 * k + 6 * m].reshape(m, 6), tail[7 * k + 6 * m:7 * (k + m)])
        if response:
            resp = (tail[7 * (k + m):7 * (k + m) + k], float(tail[-1]))
        try:
            if not flags & _FLAG_WRENCH and f[50:56].any():
                raise DatagramError("malformed", "a wrench without the wrench flag")
            return cls(name.decode("ascii"), seq, cycle, f[0], f[2:8],
                       IDENTITY6 if identity else H, f[1], f[8:14] if f[8:14].any() else None,
                       bool(flags & _FLAG_COOPERATING), arm,
                       f[50:56] if flags & _FLAG_WRENCH else None, damp, resp,
                       bool(flags & _FLAG_FAULT_STOP))
        except ValueError as exc:  # e.g. NaN in a field
            raise DatagramError("malformed", str(exc)) from None

    def __repr__(self) -> str:
        return (f"Datagram(sender={self.sender!r}, seq={self.seq}, cycle={self.cycle}, "
                f"send_time={self.send_time:.3f}, cooperating={self.cooperating}, "
                f"fault_stop={self.fault_stop}, "
                f"identity={self.motion_space_is_identity}, "
                f"arm_rows={0 if self.arm_constraint is None else len(self.arm_constraint[1])})")
