"""What Zenoh's shared-memory transport and the ``lowlatency`` mode buy for the lockstep.

The lockstep's cost is one round trip per control step between two Python processes (the
simulator's state out, the autopilot's motor command back; ~200-byte payloads). This times that
round trip in isolation: a responder process echoes every ``ping`` sample on ``pong``, the
caller publishes the next ping when the pong arrives (received on a FIFO channel in its own
thread, as the lockstep shells do), for each transport set-up in the same run:

- ``default``: the stack's configuration (TCP on loopback; this wheel has shared memory on,
  with ``transport_optimization`` for messages ≥ 3 072 bytes, so a 200-byte put never uses it);
- ``shm_auto``: the size threshold lowered to 1 byte, payloads still plain bytes (the
  transport copies them into shared memory), both ways;
- ``shm``: the same threshold, and every payload written into a shared-memory buffer by the
  caller (``zenoh.shm.ShmProvider``), both ways;
- ``lowlatency``: ``transport/unicast/lowlatency`` on both sides (QoS off, as Zenoh requires);
- ``express``: both publishers declared ``express`` (each sample sent at once, not batched);
- ``nobatch``: batching off in the transmission queue (``transport/link/tx/queue/batching``);
- ``callback``: both sides answer inside the subscriber's callback (Zenoh's receive thread)
  instead of a FIFO channel read by a Python thread, so no thread wakes per message;
- ``unix``: a Unix socket (``unixsock-stream/``) instead of TCP on loopback;
- ``unix_lowlatency``: a Unix socket and ``lowlatency`` — the stack's lockstep link
  (:meth:`protocol.session.ZenohConfig.for_lockstep_link`).

    python benchmarks/bench_zenoh_transport.py [--round-trips 5000] [--repeats 3] [--size 200]

Prints round trips per second (best of the repeats) and each mode's ratio to ``default``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence

import zenoh

MODES = ("default", "shm_auto", "shm", "lowlatency", "express", "nobatch", "callback", "unix",
         "unix_lowlatency")


def _config(mode: str, listen: str | None, connect: str | None) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    if mode in ("shm", "shm_auto"):
        config.insert_json5("transport/shared_memory/enabled", "true")
        config.insert_json5("transport/shared_memory/transport_optimization/"
                            "message_size_threshold", "1")
    if mode == "nobatch":
        config.insert_json5("transport/link/tx/queue/batching/enabled", "false")
    if mode in ("lowlatency", "unix_lowlatency"):
        config.insert_json5("transport/unicast/lowlatency", "true")
        config.insert_json5("transport/unicast/qos/enabled", "false")
    return config


def _payload(provider: object | None, data: bytes) -> object:
    """``data`` as a put's payload: bytes, or a shared-memory buffer filled with it."""
    if provider is None:
        return data
    import zenoh.shm

    assert isinstance(provider, zenoh.shm.ShmProvider)
    buf = provider.alloc(len(data), policy=zenoh.shm.BlockOn())
    buf[:] = data
    return buf


def _provider(mode: str) -> object | None:
    if mode != "shm":
        return None
    import zenoh.shm

    return zenoh.shm.ShmProvider.default_backend(1 << 22)


def respond(mode: str, endpoint: str, prefix: str) -> None:
    """The responder: echo every ``<prefix>/ping`` on ``<prefix>/pong`` until stdin closes."""
    session = zenoh.open(_config(mode, None, endpoint))
    provider = _provider(mode)
    pong = session.declare_publisher(f"{prefix}/pong", express=mode == "express")
    if mode == "callback":
        import threading
        done = threading.Event()

        def echo(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            if data == b"stop":
                done.set()
            else:
                pong.put(data)

        cb_sub = session.declare_subscriber(f"{prefix}/ping", echo)
        print("ready", flush=True)
        done.wait()
        cb_sub.undeclare()
        session.close()
        return
    sub = session.declare_subscriber(f"{prefix}/ping", zenoh.handlers.FifoChannel(16))
    print("ready", flush=True)
    try:
        for sample in sub:
            data = sample.payload.to_bytes()
            if data == b"stop":
                break
            pong.put(_payload(provider, data))  # type: ignore[arg-type]
    finally:
        session.close()


def measure(mode: str, port: int, round_trips: int, size: int) -> float:
    """Round trips per second of one mode (a fresh responder process)."""
    endpoint = (f"unixsock-stream/{tempfile.gettempdir()}/canopy-bench-zt-{port}.sock"
                if mode.startswith("unix") else f"tcp/127.0.0.1:{port}")
    prefix = f"bench_zt/{mode}/{port}"
    session = zenoh.open(_config(mode, endpoint, None))
    responder = subprocess.Popen([sys.executable, __file__, "--respond", mode, endpoint, prefix],
                                 stdout=subprocess.PIPE, text=True)
    try:
        assert responder.stdout is not None and responder.stdout.readline().strip() == "ready"
        provider = _provider(mode)
        ping = session.declare_publisher(f"{prefix}/ping", express=mode == "express")
        sub = session.declare_subscriber(f"{prefix}/pong", zenoh.handlers.FifoChannel(16))
        data = bytes(size)
        while sub.try_recv() is None:  # until the link carries samples both ways
            ping.put(data)
            time.sleep(0.05)
        while sub.try_recv() is not None:
            pass
        if mode == "callback":
            sub.undeclare()
            import threading
            finished = threading.Event()
            left = [round_trips]

            def again(sample: zenoh.Sample) -> None:
                left[0] -= 1
                if left[0] <= 0:
                    finished.set()
                else:
                    ping.put(data)

            cb = session.declare_subscriber(f"{prefix}/pong", again)
            time.sleep(0.2)
            start = time.perf_counter()
            ping.put(data)
            finished.wait()
            rate = round_trips / (time.perf_counter() - start)
            cb.undeclare()
            ping.put(b"stop")
            return rate
        start = time.perf_counter()
        for _ in range(round_trips):
            ping.put(_payload(provider, data))  # type: ignore[arg-type]
            sub.recv()
        rate = round_trips / (time.perf_counter() - start)
        ping.put(b"stop")
        return rate
    finally:
        responder.wait(timeout=10)
        session.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Measure every mode ``--repeats`` times, interleaved, and print the table as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=200, help="payload bytes (default 200)")
    parser.add_argument("--port", type=int, default=17811)
    parser.add_argument("--respond", nargs=3, metavar=("MODE", "ENDPOINT", "PREFIX"),
                        help=argparse.SUPPRESS)
    ns = parser.parse_args(argv)
    if ns.respond:
        respond(*ns.respond)
        return 0
    runs: dict[str, list[float]] = {m: [] for m in MODES}
    for repeat in range(ns.repeats):
        for k, mode in enumerate(MODES):
            port = ns.port + len(MODES) * repeat + k
            runs[mode].append(measure(mode, port, ns.round_trips, ns.size))
    best = {m: max(v) for m, v in runs.items()}
    print(json.dumps({"round_trips_per_s": {m: round(v) for m, v in best.items()},
                      "runs": {m: [round(x) for x in v] for m, v in runs.items()},
                      "ratio_to_default": {m: round(v / best["default"], 3)
                                           for m, v in best.items()},
                      "payload_bytes": ns.size}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
