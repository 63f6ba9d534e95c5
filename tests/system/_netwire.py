"""A user-space network wire: netem's delay and random loss where the kernel has no netem.

``python _netwire.py DEV_A DEV_B --delay-ms 20 --loss 0.01`` (root, in the namespace that
holds both devices): every Ethernet frame received on one device is sent out of the other
``--delay-ms`` later, in order, unless dropped (probability ``--loss``, each way). Prints
``forwarding`` once ready, then a count line every second.

``python _netwire.py --no-offload DEV``: turn off the device's checksum, scatter-gather,
TSO and GSO offloads (the ``ethtool -K`` ioctls), so the frames the wire reads carry
their checksums and are no larger than the MTU.
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import heapq
import random
import select
import socket
import struct
import threading
import time

ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4
SIOCETHTOOL = 0x8946
ETHTOOL_OFF = (0x17, 0x19, 0x1F, 0x24)  # ETHTOOL_STXCSUM, _SSG, _STSO, _SGSO


def no_offload(dev: str) -> None:
    """Turn off the offloads of ``dev`` (see the module doc)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for cmd in ETHTOOL_OFF:
            value = ctypes.create_string_buffer(struct.pack("II", cmd, 0))
            ifreq = struct.pack("16sP", dev.encode(), ctypes.addressof(value)) + bytes(16)
            fcntl.ioctl(sock.fileno(), SIOCETHTOOL, ifreq)


def run(dev_a: str, dev_b: str, delay_s: float, loss: float, seed: int) -> None:
    """Forward frames between the two devices forever (see the module doc)."""
    socks = []
    for dev in (dev_a, dev_b):
        sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        sock.bind((dev, 0))
        socks.append(sock)
    other = {socks[0]: socks[1], socks[1]: socks[0]}
    rng = random.Random(seed)
    queue: list[tuple[float, int, socket.socket, bytes]] = []
    ready = threading.Condition()
    counts = {"forwarded": 0, "dropped": 0, "send_errors": 0}

    def sender() -> None:
        while True:
            with ready:
                while not queue or queue[0][0] > time.monotonic():
                    ready.wait(None if not queue else queue[0][0] - time.monotonic())
                _due, _n, out, frame = heapq.heappop(queue)
            try:
                out.send(frame)
                counts["forwarded"] += 1
            except OSError:  # the far device is down (the link cut): the frame is lost
                counts["send_errors"] += 1

    threading.Thread(target=sender, daemon=True).start()
    print("forwarding", flush=True)
    n = 0
    next_report = time.monotonic() + 1.0
    while True:
        readable, _, _ = select.select(socks, [], [], 1.0)
        for sock in readable:
            frame, address = sock.recvfrom(65536)
            if address[2] == PACKET_OUTGOING:  # our own sends, seen on the way out
                continue
            if rng.random() < loss:
                counts["dropped"] += 1
                continue
            n += 1
            with ready:
                heapq.heappush(queue, (time.monotonic() + delay_s, n, other[sock], frame))
                ready.notify()
        if time.monotonic() >= next_report:
            next_report += 1.0
            print(counts, flush=True)


def main() -> None:
    """Command line (see the module doc)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("devices", nargs="+")
    parser.add_argument("--delay-ms", type=float, default=0.0)
    parser.add_argument("--loss", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-offload", action="store_true")
    args = parser.parse_args()
    if args.no_offload:
        for dev in args.devices:
            no_offload(dev)
        return
    run(args.devices[0], args.devices[1], args.delay_ms / 1000.0, args.loss, args.seed)


if __name__ == "__main__":
    main()
