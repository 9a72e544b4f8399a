"""Binary serial protocol between the rig microcontroller and the host DAQ driver.

Shared by the rig emulator (device side) and the DAQ driver (host side); the wire format is
documented for users in ``docs/protocol.md``. A frame is::

    A5 5A | version u8 | type u8 | seq u16 | length u16 | payload (length bytes) | crc32 u32

All integers are little-endian. The CRC-32 (ISO-HDLC, the one ``zlib.crc32`` computes) covers
version..payload. The decoder accepts a frame only if the version, type, length (exact for
fixed-size types, at most ``MAX_PAYLOAD`` otherwise) and CRC all check, and resynchronises
byte by byte after anything else, so it never yields a frame that failed its CRC.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

import numpy as np

from psr_ros.errors import InputError, PsrError

PROTOCOL_VERSION = 2
"""Protocol version carried in every frame header and in HELLO / HELLO_ACK.

Version 2: the emergency stop is cleared only by RESET_ESTOP (ARM is refused while it is
latched), HELLO disarms, and the rig's watchdog is fed by COMMAND frames alone."""

SYNC = b'\xa5\x5a'
"""Two sync bytes that start every frame."""

HEADER = struct.Struct('<2sBBHH')
"""Sync, version, type, frame sequence number, payload length."""

CRC = struct.Struct('<I')

HEADER_SIZE = HEADER.size
CRC_SIZE = CRC.size
OVERHEAD = HEADER_SIZE + CRC_SIZE
"""Bytes a frame adds to its payload: 8 header + 4 CRC."""

MAX_PAYLOAD = 256
"""Largest payload accepted, bytes. Bounds how far the decoder waits on a corrupt length."""

MAX_TEXT = 64
"""Longest rig name / firmware string in HELLO_ACK, bytes of UTF-8."""

SEQ_MODULO = 1 << 16
"""Frame sequence numbers wrap at this value."""


class ProtocolError(PsrError, ValueError):
    """A message or frame cannot be encoded or decoded as the protocol defines it."""


class FrameType(enum.IntEnum):
    """Frame type byte. Directions: H = host to rig, R = rig to host."""

    HELLO = 0x01
    """H: ask the rig to identify itself."""
    HELLO_ACK = 0x02
    """R: protocol version, rig name, degrees of freedom, sample rate, firmware."""
    SAMPLE = 0x10
    """R: one DAQ sample."""
    COMMAND = 0x20
    """H: tailplane deflection command."""
    ARM = 0x21
    """H: let the servo follow commands."""
    DISARM = 0x22
    """H: move the tailplane to the safe deflection and ignore commands."""
    ESTOP = 0x23
    """H: emergency stop; latched until RESET_ESTOP."""
    RESET_ESTOP = 0x24
    """H: clear a latched emergency stop; the rig stays disarmed."""
    HEARTBEAT = 0x30
    """H/R: link keep-alive and clock exchange; it does not feed the rig's command watchdog."""
    ACK = 0x40
    """R: a host frame was accepted."""
    NACK = 0x41
    """R: a host frame was rejected, with an error code."""
    STATUS = 0x50
    """R: status bits and the rig's own link counters (1 Hz)."""


class NackCode(enum.IntEnum):
    """Why the rig rejected a host frame (payload of NACK)."""

    NOT_ARMED = 1
    """COMMAND while disarmed: send ARM first."""
    ESTOP_LATCHED = 2
    """ARM or COMMAND while the emergency stop is latched: clear the cause, RESET_ESTOP, ARM."""
    LIMIT_LATCHED = 3
    """ARM or COMMAND while a gimbal stop is latched: recentre the model, then ARM."""
    BAD_VALUE = 4
    """A payload value is not finite or outside what the rig accepts."""
    UNSUPPORTED_VERSION = 5
    """HELLO with a protocol version the firmware does not speak."""
    UNKNOWN_TYPE = 6
    """A frame type the firmware does not handle in this direction."""
    BUSY = 7
    """The rig cannot act now (e.g. homing); retry later."""


class Status(enum.IntFlag):
    """Bits of the SAMPLE / STATUS ``status`` field; same values as RigSample.STATUS_*.

    The rig sets ARMED, LIMIT_THETA, LIMIT_GAMMA, ESTOP, WATCHDOG and CLAMPED; STALE_LINK and
    SEQ_GAP are added by the host driver and never sent by the rig.
    """

    ARMED = 1
    LIMIT_THETA = 2
    LIMIT_GAMMA = 4
    ESTOP = 8
    WATCHDOG = 16
    STALE_LINK = 32
    CLAMPED = 64
    SEQ_GAP = 128


# --- payloads -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hello:
    """HELLO (host to rig): asks the rig to identify itself.

    Attributes:
        protocol_version: Highest protocol version the host speaks.
    """

    protocol_version: int = PROTOCOL_VERSION

    FRAME_TYPE: ClassVar[FrameType] = FrameType.HELLO
    _S: ClassVar[struct.Struct] = struct.Struct('<B')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return _pack(self._S, self.protocol_version)

    @classmethod
    def unpack(cls, payload: bytes) -> Hello:
        """Decode a payload produced by :meth:`pack`."""
        return cls(*_unpack(cls._S, payload, cls.FRAME_TYPE))


@dataclass(frozen=True)
class HelloAck:
    """HELLO_ACK (rig to host): identity and configuration of the rig.

    Attributes:
        protocol_version: Protocol version the rig speaks.
        dof: Degrees of freedom of the rig (1: pitch only, 2: pitch and heave).
        sample_rate: SAMPLE rate, Hz.
        rig_name: Rig name, UTF-8, at most ``MAX_TEXT`` bytes.
        firmware: Firmware version string, UTF-8, at most ``MAX_TEXT`` bytes.
    """

    protocol_version: int
    dof: int
    sample_rate: float
    rig_name: str
    firmware: str

    FRAME_TYPE: ClassVar[FrameType] = FrameType.HELLO_ACK
    _S: ClassVar[struct.Struct] = struct.Struct('<BBf')

    def pack(self) -> bytes:
        """Return the payload bytes: fixed part, then two u8-length-prefixed UTF-8 strings."""
        if not (math.isfinite(self.sample_rate) and self.sample_rate > 0):
            raise ProtocolError(
                f'HELLO_ACK sample_rate must be a positive finite number of Hz, '
                f'got {self.sample_rate!r}'
            )
        out = bytearray(_pack(self._S, self.protocol_version, self.dof, self.sample_rate))
        for name, text in (('rig_name', self.rig_name), ('firmware', self.firmware)):
            raw = text.encode('utf-8')
            if len(raw) > MAX_TEXT:
                raise ProtocolError(
                    f'HELLO_ACK {name} is {len(raw)} bytes of UTF-8, more than the {MAX_TEXT} '
                    f'allowed: shorten it'
                )
            out.append(len(raw))
            out += raw
        return bytes(out)

    @classmethod
    def unpack(cls, payload: bytes) -> HelloAck:
        """Decode a payload produced by :meth:`pack`."""
        size = cls._S.size
        if len(payload) < size + 2:
            raise ProtocolError(
                f'HELLO_ACK payload is {len(payload)} bytes, needs at least {size + 2}'
            )
        version, dof, rate = cls._S.unpack_from(payload)
        texts: list[str] = []
        pos = size
        for name in ('rig_name', 'firmware'):
            if pos >= len(payload):
                raise ProtocolError(f'HELLO_ACK payload ends before its {name} length byte')
            n = payload[pos]
            raw = payload[pos + 1 : pos + 1 + n]
            if len(raw) != n:
                raise ProtocolError(f'HELLO_ACK {name} claims {n} bytes but only {len(raw)} follow')
            try:
                texts.append(raw.decode('utf-8'))
            except UnicodeDecodeError as err:
                raise ProtocolError(f'HELLO_ACK {name} is not valid UTF-8: {err}') from err
            pos += 1 + n
        if pos != len(payload):
            raise ProtocolError(
                f'HELLO_ACK payload has {len(payload) - pos} trailing bytes after the firmware'
            )
        return cls(version, dof, rate, texts[0], texts[1])


@dataclass(frozen=True)
class Sample:
    """SAMPLE (rig to host): one DAQ sample, float32 on the wire.

    The 16-bit ADC quantisation happens in the rig (or the emulator's sensor model); the wire
    carries the converted SI values as float32.

    Attributes:
        rig_time_us: Rig clock at the sampling instant, microseconds, uint32 (wraps after
            about 71.6 min; the host unwraps it).
        sample_seq: Sample counter, uint32; a jump means lost samples.
        theta: Pitch angle to horizontal, rad.
        q: Pitch rate, rad/s.
        gamma: Heave angle, rad (0 on a 1-DOF rig).
        gamma_dot: Heave rate, rad/s.
        delta_e: Measured tailplane deflection, rad.
        delta_e_cmd: Commanded deflection in force at this sample, rad.
        airspeed: Airspeed, m/s.
        status: :class:`Status` bits.
    """

    rig_time_us: int
    sample_seq: int
    theta: float
    q: float
    gamma: float
    gamma_dot: float
    delta_e: float
    delta_e_cmd: float
    airspeed: float
    status: int

    FRAME_TYPE: ClassVar[FrameType] = FrameType.SAMPLE
    _S: ClassVar[struct.Struct] = struct.Struct('<II7fH')

    def pack(self) -> bytes:
        """Return the 38 payload bytes."""
        return _pack(
            self._S,
            self.rig_time_us,
            self.sample_seq,
            self.theta,
            self.q,
            self.gamma,
            self.gamma_dot,
            self.delta_e,
            self.delta_e_cmd,
            self.airspeed,
            self.status,
        )

    @classmethod
    def unpack(cls, payload: bytes) -> Sample:
        """Decode a payload produced by :meth:`pack`."""
        return cls(*_unpack(cls._S, payload, cls.FRAME_TYPE))


@dataclass(frozen=True)
class Command:
    """COMMAND (host to rig): tailplane deflection command.

    Attributes:
        delta_e_cmd: Requested deflection, rad. The rig clamps it to the servo envelope (and
            sets ``Status.CLAMPED``); a non-finite value is rejected with ``BAD_VALUE``.
    """

    delta_e_cmd: float

    FRAME_TYPE: ClassVar[FrameType] = FrameType.COMMAND
    _S: ClassVar[struct.Struct] = struct.Struct('<f')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return _pack(self._S, self.delta_e_cmd)

    @classmethod
    def unpack(cls, payload: bytes) -> Command:
        """Decode a payload produced by :meth:`pack`."""
        return cls(*_unpack(cls._S, payload, cls.FRAME_TYPE))


class _NoPayload:
    """An order without payload: an empty payload packs and unpacks to the class itself."""

    FRAME_TYPE: ClassVar[FrameType]

    def pack(self) -> bytes:
        """Return the (empty) payload."""
        return b''

    @classmethod
    def unpack(cls, payload: bytes) -> Self:
        """Decode an empty payload."""
        _expect_empty(payload, cls.FRAME_TYPE)
        return cls()


@dataclass(frozen=True)
class Arm(_NoPayload):
    """ARM (host to rig): let the servo follow commands; refused while ESTOP is latched."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.ARM


@dataclass(frozen=True)
class Disarm(_NoPayload):
    """DISARM (host to rig): tailplane to the safe deflection, commands ignored."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.DISARM


@dataclass(frozen=True)
class Estop(_NoPayload):
    """ESTOP (host to rig): emergency stop, latched until RESET_ESTOP."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.ESTOP


@dataclass(frozen=True)
class ResetEstop(_NoPayload):
    """RESET_ESTOP (host to rig): clear the emergency-stop latch; the rig stays disarmed."""

    FRAME_TYPE: ClassVar[FrameType] = FrameType.RESET_ESTOP


@dataclass(frozen=True)
class Heartbeat:
    """HEARTBEAT (both directions): keep-alive.

    Attributes:
        time_us: Sender's clock, microseconds, uint32 (wraps); lets the receiver estimate
            round trip and clock drift.
    """

    time_us: int

    FRAME_TYPE: ClassVar[FrameType] = FrameType.HEARTBEAT
    _S: ClassVar[struct.Struct] = struct.Struct('<I')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return _pack(self._S, self.time_us)

    @classmethod
    def unpack(cls, payload: bytes) -> Heartbeat:
        """Decode a payload produced by :meth:`pack`."""
        return cls(*_unpack(cls._S, payload, cls.FRAME_TYPE))


@dataclass(frozen=True)
class Ack:
    """ACK (rig to host): the host frame ``acked_seq`` of type ``acked_type`` was accepted.

    Attributes:
        acked_type: Frame type byte of the accepted frame.
        acked_seq: Frame sequence number of the accepted frame.
    """

    acked_type: int
    acked_seq: int

    FRAME_TYPE: ClassVar[FrameType] = FrameType.ACK
    _S: ClassVar[struct.Struct] = struct.Struct('<BH')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return _pack(self._S, self.acked_type, self.acked_seq)

    @classmethod
    def unpack(cls, payload: bytes) -> Ack:
        """Decode a payload produced by :meth:`pack`."""
        return cls(*_unpack(cls._S, payload, cls.FRAME_TYPE))


@dataclass(frozen=True)
class Nack:
    """NACK (rig to host): the host frame ``acked_seq`` was rejected.

    Attributes:
        acked_type: Frame type byte of the rejected frame.
        acked_seq: Frame sequence number of the rejected frame.
        code: :class:`NackCode` value (kept as int so unknown future codes still decode).
    """

    acked_type: int
    acked_seq: int
    code: int

    FRAME_TYPE: ClassVar[FrameType] = FrameType.NACK
    _S: ClassVar[struct.Struct] = struct.Struct('<BHB')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return _pack(self._S, self.acked_type, self.acked_seq, self.code)

    @classmethod
    def unpack(cls, payload: bytes) -> Nack:
        """Decode a payload produced by :meth:`pack`."""
        return cls(*_unpack(cls._S, payload, cls.FRAME_TYPE))


@dataclass(frozen=True)
class StatusReport:
    """STATUS (rig to host, 1 Hz): status bits and the rig's receive counters.

    Attributes:
        status: :class:`Status` bits.
        rx_frames_ok: Valid host frames the rig has received since boot, uint32.
        rx_crc_errors: Host frames the rig discarded for a bad CRC since boot, uint32.
    """

    status: int
    rx_frames_ok: int
    rx_crc_errors: int

    FRAME_TYPE: ClassVar[FrameType] = FrameType.STATUS
    _S: ClassVar[struct.Struct] = struct.Struct('<HII')

    def pack(self) -> bytes:
        """Return the payload bytes."""
        return _pack(self._S, self.status, self.rx_frames_ok, self.rx_crc_errors)

    @classmethod
    def unpack(cls, payload: bytes) -> StatusReport:
        """Decode a payload produced by :meth:`pack`."""
        return cls(*_unpack(cls._S, payload, cls.FRAME_TYPE))


Message = (
    Hello
    | HelloAck
    | Sample
    | Command
    | Arm
    | Disarm
    | Estop
    | ResetEstop
    | Heartbeat
    | Ack
    | Nack
    | StatusReport
)
"""Any decoded payload."""

MESSAGE_CLASSES: dict[FrameType, type[Message]] = {
    cls.FRAME_TYPE: cls
    for cls in (
        Hello,
        HelloAck,
        Sample,
        Command,
        Arm,
        Disarm,
        Estop,
        ResetEstop,
        Heartbeat,
        Ack,
        Nack,
        StatusReport,
    )
}


def _pack(s: struct.Struct, *values: object) -> bytes:
    try:
        return s.pack(*values)
    except struct.error as err:
        raise ProtocolError(f'cannot pack {values!r} as {s.format!r}: {err}') from err


def _unpack(s: struct.Struct, payload: bytes, frame_type: FrameType) -> tuple[Any, ...]:
    if len(payload) != s.size:
        raise ProtocolError(
            f'{frame_type.name} payload is {len(payload)} bytes, the protocol defines {s.size}'
        )
    return s.unpack(payload)


def _expect_empty(payload: bytes, frame_type: FrameType) -> None:
    if payload:
        raise ProtocolError(f'{frame_type.name} has no payload, got {len(payload)} bytes')


def _fixed_size(cls: type[Message]) -> int | None:
    if cls is HelloAck:
        return None
    s = getattr(cls, '_S', None)
    return 0 if s is None else s.size


PAYLOAD_SIZE: dict[int, int | None] = {
    int(t): _fixed_size(cls) for t, cls in MESSAGE_CLASSES.items()
}
"""Exact payload size per frame type in bytes; None for variable-size (HELLO_ACK)."""

# The tightest bound per type keeps a corrupt length field from stalling the decoder longer
# than the longest frame of that type could.
_MAX_SIZE: dict[int, int] = {
    t: (HelloAck._S.size + 2 * (1 + MAX_TEXT) if n is None else n) for t, n in PAYLOAD_SIZE.items()
}


# --- frames -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """One CRC-checked frame as read from the wire.

    Attributes:
        frame_type: Frame type.
        seq: Frame sequence number of the sender, uint16 (wraps).
        payload: Payload bytes.
        version: Protocol version from the header.
    """

    frame_type: FrameType
    seq: int
    payload: bytes
    version: int = PROTOCOL_VERSION

    def decode(self) -> Message:
        """Decode the payload into its message dataclass.

        Raises:
            ProtocolError: If the payload does not match the type's layout.
        """
        return MESSAGE_CLASSES[self.frame_type].unpack(self.payload)

    def encode(self) -> bytes:
        """Return the frame's wire bytes."""
        return encode_frame(self.frame_type, self.seq, self.payload, version=self.version)


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def encode_frame(
    frame_type: FrameType | int, seq: int, payload: bytes = b'', *, version: int = PROTOCOL_VERSION
) -> bytes:
    """Build a frame's wire bytes.

    Args:
        frame_type: Frame type byte.
        seq: Sender's frame sequence number; taken modulo 65536.
        payload: Payload bytes, at most ``MAX_PAYLOAD``.
        version: Protocol version byte.

    Returns:
        Sync, header, payload and CRC.

    Raises:
        ProtocolError: If the payload is too long or the type is unknown.
    """
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f'payload is {len(payload)} bytes, more than MAX_PAYLOAD={MAX_PAYLOAD}')
    if int(frame_type) not in PAYLOAD_SIZE:
        raise ProtocolError(
            f'unknown frame type 0x{int(frame_type):02x}; known: '
            + ', '.join(f'{t.name}=0x{int(t):02x}' for t in FrameType)
        )
    head = HEADER.pack(SYNC, version, int(frame_type), seq % SEQ_MODULO, len(payload))
    body = head[2:] + payload
    return SYNC + body + CRC.pack(crc32(body))


def encode_message(message: Message, seq: int) -> bytes:
    """Build the wire bytes of a frame carrying ``message``.

    Args:
        message: Any payload dataclass (:class:`Sample`, :class:`Command`, ...).
        seq: Sender's frame sequence number; taken modulo 65536.

    Returns:
        Frame bytes.

    Raises:
        ProtocolError: If a field does not fit its wire type.
    """
    return encode_frame(message.FRAME_TYPE, seq, message.pack())


def decode_message(frame: Frame) -> Message:
    """Decode a frame's payload; same as ``frame.decode()``."""
    return frame.decode()


# --- decoder ------------------------------------------------------------------------------------


@dataclass
class DecoderStats:
    """Counters of a :class:`FrameDecoder`.

    ``bytes_fed == bytes_in_frames + bytes_discarded + bytes_buffered`` always holds.

    Attributes:
        bytes_fed: Bytes passed to ``feed``.
        bytes_in_frames: Bytes of accepted frames.
        bytes_discarded: Bytes skipped while searching for a frame.
        frames_ok: Frames accepted (CRC good).
        crc_errors: Candidate frames whose CRC failed.
        bad_version: Candidate headers with another protocol version.
        unknown_type: Candidate headers with an unknown frame type.
        bad_length: Candidate headers whose length does not fit the type.
        oversize: Candidate headers claiming more than ``MAX_PAYLOAD`` bytes.
        resyncs: Times the decoder lost lock and had to search for the next frame.
    """

    bytes_fed: int = 0
    bytes_in_frames: int = 0
    bytes_discarded: int = 0
    frames_ok: int = 0
    crc_errors: int = 0
    bad_version: int = 0
    unknown_type: int = 0
    bad_length: int = 0
    oversize: int = 0
    resyncs: int = 0


class FrameDecoder:
    """Incremental frame decoder that resynchronises after any corruption.

    Feed it whatever the serial port returns; it yields only frames whose header checks and
    whose CRC matches. After a bad candidate it advances one byte and searches for the next
    sync pair, so a frame that follows corruption is found again; the length check bounds the
    wait on a corrupt length field to ``MAX_PAYLOAD + OVERHEAD`` bytes.

    Args:
        version: Protocol version to accept.
    """

    # Compacting the buffer only past this many consumed bytes keeps feed() O(n) overall.
    _COMPACT = 1 << 16

    def __init__(self, version: int = PROTOCOL_VERSION) -> None:
        self.version = version
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._pos = 0
        self._locked = True

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf) - self._pos

    def reset(self) -> None:
        """Drop buffered bytes (e.g. after reopening the port); they count as discarded."""
        self.stats.bytes_discarded += self.buffered
        self._buf.clear()
        self._pos = 0
        self._locked = True

    def _discard(self, n: int) -> None:
        if self._locked:
            self.stats.resyncs += 1
            self._locked = False
        self.stats.bytes_discarded += n
        self._pos += n

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Add received bytes and return every frame completed by them.

        Args:
            data: Bytes as read from the link.

        Returns:
            Accepted frames in stream order.
        """
        st = self.stats
        st.bytes_fed += len(data)
        buf = self._buf
        buf += data
        out: list[Frame] = []
        pos = self._pos
        end = len(buf)
        sizes = PAYLOAD_SIZE
        version = self.version
        while True:
            i = buf.find(SYNC, pos)
            if i < 0:
                # Keep a trailing first sync byte: its partner may arrive in the next read.
                keep = 1 if end > pos and buf[end - 1] == SYNC[0] else 0
                if end - keep > pos:
                    self._pos = pos
                    self._discard(end - keep - pos)
                    pos = self._pos
                break
            if i > pos:
                self._pos = pos
                self._discard(i - pos)
                pos = i
            if end - pos < HEADER_SIZE:
                break
            _, ver, ftype, seq, length = HEADER.unpack_from(buf, pos)
            reject = None
            if ver != version:
                st.bad_version += 1
                reject = True
            elif ftype not in sizes:
                st.unknown_type += 1
                reject = True
            elif length > MAX_PAYLOAD:
                st.oversize += 1
                reject = True
            else:
                fixed = sizes[ftype]
                if length != fixed and (fixed is not None or length > _MAX_SIZE[ftype]):
                    st.bad_length += 1
                    reject = True
            if reject:
                self._pos = pos
                self._discard(1)
                pos = self._pos
                continue
            total = OVERHEAD + length
            if end - pos < total:
                break
            crc_end = pos + HEADER_SIZE + length
            (crc,) = CRC.unpack_from(buf, crc_end)
            if zlib.crc32(memoryview(buf)[pos + 2 : crc_end]) != crc:
                st.crc_errors += 1
                self._pos = pos
                self._discard(1)
                pos = self._pos
                continue
            out.append(Frame(FrameType(ftype), seq, bytes(buf[pos + HEADER_SIZE : crc_end]), ver))
            st.frames_ok += 1
            st.bytes_in_frames += total
            self._locked = True
            pos += total
        self._pos = pos
        if pos >= self._COMPACT or pos == end:
            del buf[:pos]
            self._pos = 0
        return out


# --- fault injection ----------------------------------------------------------------------------


class FaultSpecError(InputError):
    """A ``--faults`` specification cannot be parsed."""


@dataclass(frozen=True)
class FaultSpec:
    """Link faults to inject, parsed from ``key=value`` pairs separated by commas.

    Example: ``bit_error=1e-4,drop=1e-3,insert=1e-3,truncate=0.01,stall=0.01:0.2,
    disconnect=0.001:2``.

    Attributes:
        bit_error: Probability that each bit is flipped (bit error rate).
        drop: Probability that each byte is dropped.
        insert: Probability that a random byte is inserted after each byte.
        truncate: Probability per ``apply`` call (one frame on the emulator) that the chunk is
            cut at a random point.
        stall_rate: Stalls per second (Poisson) during which the sender sends nothing, 1/s.
        stall_duration: Length of each stall, s.
        disconnect_rate: Disconnects per second (Poisson), 1/s.
        disconnect_duration: Time the link stays down after a disconnect, s.
    """

    bit_error: float = 0.0
    drop: float = 0.0
    insert: float = 0.0
    truncate: float = 0.0
    stall_rate: float = 0.0
    stall_duration: float = 0.0
    disconnect_rate: float = 0.0
    disconnect_duration: float = 1.0

    _KEYS: ClassVar[dict[str, str]] = {
        'bit_error': 'probability per bit, e.g. bit_error=1e-5',
        'drop': 'probability per byte, e.g. drop=1e-4',
        'insert': 'probability per byte, e.g. insert=1e-4',
        'truncate': 'probability per frame, e.g. truncate=0.001',
        'stall': 'RATE:DURATION, stalls per second and seconds, e.g. stall=0.01:0.2',
        'disconnect': 'RATE[:DURATION], per second and seconds, e.g. disconnect=0.001:2',
    }

    @property
    def any(self) -> bool:
        """True if any fault is enabled."""
        return any(
            v > 0
            for v in (
                self.bit_error,
                self.drop,
                self.insert,
                self.truncate,
                self.stall_rate,
                self.disconnect_rate,
            )
        )

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """Parse a specification such as ``"bit_error=1e-4,drop=1e-3,stall=0.01:0.2"``.

        An empty string or ``"none"`` means no faults.

        Raises:
            FaultSpecError: Naming the offending item, what was expected and the valid keys.
        """
        text = text.strip()
        if text in ('', 'none'):
            return cls()
        values: dict[str, float] = {}
        seen: set[str] = set()
        for item in text.split(','):
            item = item.strip()
            if not item:
                continue
            key, sep, value = item.partition('=')
            key = key.strip()
            if not sep:
                raise FaultSpecError(
                    f'fault item {item!r} has no "=": write KEY=VALUE, keys: {cls._help()}'
                )
            if key not in cls._KEYS:
                raise FaultSpecError(f'unknown fault {key!r}; valid: {cls._help()}')
            if key in seen:
                raise FaultSpecError(f'fault {key!r} given twice in {text!r}')
            seen.add(key)
            parts = [p.strip() for p in value.split(':')]
            if key == 'stall' and len(parts) != 2:
                raise FaultSpecError(f'stall={value!r}: expected {cls._KEYS["stall"]}')
            if key == 'disconnect' and len(parts) not in (1, 2):
                raise FaultSpecError(f'disconnect={value!r}: expected {cls._KEYS["disconnect"]}')
            if key not in ('stall', 'disconnect') and len(parts) != 1:
                raise FaultSpecError(f'{key}={value!r}: expected {cls._KEYS[key]}')
            nums = [cls._number(key, p) for p in parts]
            if key in ('bit_error', 'drop', 'insert', 'truncate'):
                if nums[0] > 1:
                    raise FaultSpecError(f'{key}={value!r} is a probability and must be in [0, 1]')
                values[key] = nums[0]
            elif key == 'stall':
                values['stall_rate'], values['stall_duration'] = nums
            else:
                values['disconnect_rate'] = nums[0]
                if len(nums) == 2:
                    values['disconnect_duration'] = nums[1]
        return cls(**values)

    @classmethod
    def _number(cls, key: str, text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise FaultSpecError(
                f'{key}: {text!r} is not a number; expected {cls._KEYS[key]}'
            ) from None
        if not math.isfinite(v) or v < 0:
            raise FaultSpecError(f'{key}: {text!r} must be finite and >= 0')
        return v

    @classmethod
    def _help(cls) -> str:
        return '; '.join(f'{k} ({v})' for k, v in cls._KEYS.items())


@dataclass(frozen=True)
class FaultEvent:
    """A link-level fault the emulator must act on.

    Attributes:
        kind: ``'stall'`` (send nothing) or ``'disconnect'`` (close the link).
        duration: How long the fault lasts, s.
    """

    kind: str
    duration: float


@dataclass
class FaultCounters:
    """What a :class:`FaultInjector` has done so far."""

    bytes_in: int = 0
    bytes_out: int = 0
    bits_flipped: int = 0
    bytes_dropped: int = 0
    bytes_inserted: int = 0
    truncations: int = 0
    stalls: int = 0
    disconnects: int = 0


@dataclass
class FaultInjector:
    """Applies a :class:`FaultSpec` to a byte stream, reproducibly for a given seed.

    Args:
        spec: Faults to inject.
        rng: numpy Generator, or a seed for one.
    """

    spec: FaultSpec
    rng: np.random.Generator | int | None = None
    counters: FaultCounters = field(default_factory=FaultCounters)

    def __post_init__(self) -> None:
        if not isinstance(self.rng, np.random.Generator):
            self.rng = np.random.default_rng(self.rng)

    def apply(self, data: bytes) -> bytes:
        """Corrupt one chunk of outgoing bytes (bit errors, drops, inserts, truncation).

        Args:
            data: Bytes about to be written, typically one frame.

        Returns:
            The bytes to write instead (may be shorter, longer or empty).
        """
        spec = self.spec
        rng = self.rng
        assert isinstance(rng, np.random.Generator)
        c = self.counters
        c.bytes_in += len(data)
        n = len(data)
        if n == 0 or not (spec.bit_error or spec.drop or spec.insert or spec.truncate):
            c.bytes_out += n
            return bytes(data)
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if spec.bit_error:
            flips = int(rng.binomial(8 * n, spec.bit_error))
            if flips:
                bits = rng.integers(0, 8 * n, size=flips)
                np.bitwise_xor.at(arr, bits >> 3, (1 << (bits & 7)).astype(np.uint8))
                c.bits_flipped += flips
        if spec.truncate and rng.random() < spec.truncate:
            arr = arr[: int(rng.integers(0, n))]
            c.truncations += 1
        if spec.drop and len(arr):
            keep = rng.random(len(arr)) >= spec.drop
            c.bytes_dropped += int(len(arr) - keep.sum())
            arr = arr[keep]
        if spec.insert and len(arr):
            where = np.flatnonzero(rng.random(len(arr)) < spec.insert)
            if len(where):
                junk = rng.integers(0, 256, size=len(where), dtype=np.uint8)
                arr = np.insert(arr, where + 1, junk)
                c.bytes_inserted += len(where)
        out = arr.tobytes()
        c.bytes_out += len(out)
        return out

    def next_event(self, dt: float) -> FaultEvent | None:
        """Decide whether a stall or disconnect starts within the next ``dt`` seconds.

        Args:
            dt: Time since the previous call, s.

        Returns:
            The event to act on, or None. A disconnect wins if both fire.
        """
        rng = self.rng
        assert isinstance(rng, np.random.Generator)
        spec = self.spec
        if dt <= 0:
            return None
        if spec.disconnect_rate and rng.random() < -math.expm1(-spec.disconnect_rate * dt):
            self.counters.disconnects += 1
            return FaultEvent('disconnect', spec.disconnect_duration)
        if spec.stall_rate and rng.random() < -math.expm1(-spec.stall_rate * dt):
            self.counters.stalls += 1
            return FaultEvent('stall', spec.stall_duration)
        return None
