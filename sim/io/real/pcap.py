"""What a pcap file holds, without decoding it: packet count, UDP payload sizes per destination
port, and whether the file ends inside a packet record (a truncated capture).

Used by :func:`sim.io.real.read_ouster` to say how much of a short file was read and, when the
Ouster metadata does not match the packets, how they disagree (packet size, UDP port, beams).
Format: libpcap (``tcpdump.org/manpages/pcap-savefile.5``): a 24-byte global header (magic
``a1b2c3d4`` / ``a1b23c4d`` in either byte order), then per packet a 16-byte record header (ts_sec,
ts_usec, incl_len, orig_len) and ``incl_len`` bytes. Link types Ethernet (1), raw IPv4 (101 / 228)
and Linux cooked (113) are understood for the UDP port and payload length; pcapng is not.
"""
from __future__ import annotations

import os
import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

_MAGIC = {b"\xd4\xc3\xb2\xa1": "<", b"\xa1\xb2\xc3\xd4": ">", b"\x4d\x3c\xb2\xa1": "<", b"\xa1\xb2\x3c\x4d": ">"}


@dataclass
class PcapSummary:
    """``packets``: complete packet records; ``truncated``: the file ends inside a record
    (``trailing_bytes`` of it present); ``udp``: Counter of (destination port, UDP payload bytes)."""

    packets: int = 0
    truncated: bool = False
    trailing_bytes: int = 0
    udp: Counter = field(default_factory=Counter)
    pcapng: bool = False

    def sizes_on(self, port: int) -> list[int]:
        """The UDP payload sizes seen on ``port``, most frequent first."""
        return [s for (p, s), _ in self.udp.most_common() if p == port]

    def describe_ports(self, top: int = 3) -> str:
        parts = [f"{n} x {s} bytes on port {p}" for (p, s), n in self.udp.most_common(top)]
        return ", ".join(parts) if parts else "no UDP packets"


def _udp(link: int, data: bytes) -> tuple[int, int] | None:
    """(destination port, payload length) of an IPv4 UDP packet, or None."""
    if link == 1:  # Ethernet II, optionally one 802.1Q tag
        if len(data) < 14:
            return None
        off, etype = 14, struct.unpack_from(">H", data, 12)[0]
        if etype == 0x8100 and len(data) >= 18:
            off, etype = 18, struct.unpack_from(">H", data, 16)[0]
        if etype != 0x0800:
            return None
    elif link in (101, 228):
        off = 0
    elif link == 113:  # Linux cooked capture v1
        if len(data) < 16 or struct.unpack_from(">H", data, 14)[0] != 0x0800:
            return None
        off = 16
    else:
        return None
    if len(data) < off + 20 or data[off] >> 4 != 4 or data[off + 9] != 17:
        return None
    ihl = (data[off] & 0x0F) * 4
    u = off + ihl
    if len(data) < u + 8:
        return None
    port, ulen = struct.unpack_from(">H", data, u + 2)[0], struct.unpack_from(">H", data, u + 4)[0]
    return port, max(0, ulen - 8)


def scan_pcap(path: str | os.PathLike) -> PcapSummary:
    """Walk the pcap's record headers (and each packet's IP/UDP header); payloads are skipped."""
    s = PcapSummary()
    size = Path(path).stat().st_size
    with open(Path(path), "rb") as f:
        head = f.read(24)
        if len(head) < 24:
            s.truncated, s.trailing_bytes = True, len(head)
            return s
        if head[:4] == b"\x0a\x0d\x0d\x0a":
            s.pcapng = True
            return s
        bo = _MAGIC.get(head[:4])
        if bo is None:
            return s
        link = struct.unpack_from(bo + "I", head, 20)[0] & 0x0FFFFFFF
        while True:
            rh = f.read(16)
            if not rh:
                break
            if len(rh) < 16:
                s.truncated, s.trailing_bytes = True, len(rh)
                break
            incl = struct.unpack_from(bo + "I", rh, 8)[0]
            data = f.read(min(incl, 96))  # link + IP + UDP headers; skip the payload
            pos = f.tell() - len(data)
            if pos + incl > size:
                s.truncated, s.trailing_bytes = True, 16 + size - pos
                break
            f.seek(pos + incl)
            s.packets += 1
            u = _udp(link, data)
            if u is not None:
                s.udp[u] += 1
    return s
