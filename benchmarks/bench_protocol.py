"""Wire protocol and serial link figures: ``python benchmarks/bench_protocol.py``.

Prints, for BALL (firmware -> host, 200 Hz) and SERVO (host -> firmware, 200 Hz) frames:
encode cost per frame, decode cost per frame and decode frames/s with the stream fed whole
and byte by byte (the worst chunking a serial port can deliver), and the frame-to-message
latency of the real link over a raw pty (write a frame on the master, poll the link until
the message comes out).  Best of several repeats, to report the code rather than the
neighbours on a shared machine.
"""

from __future__ import annotations

import os
import pathlib
import select
import statistics
import sys
import tempfile
import time
import timeit
import tty

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from balancer_daemon.link import Link  # noqa: E402
from firmware_protocol import (  # noqa: E402
    PROTOCOL_VERSION,
    SCHEMA_HASH,
    Ball,
    FrameDecoder,
    Hello,
    Identify,
    Servo,
    encode,
)

BALL = Ball(sensor_time_us=123_456_789, x_m=0.012345, y_m=-0.023456, ball_present=True,
            beam_count=3, seq=4242)
SERVO = Servo(phi_x_rad=0.123456, phi_y_rad=-0.054321, seq=4242)
FRAMES_PER_STREAM = 2000
REPEATS = 5


def best_us(fn, number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=REPEATS)) / number * 1e6


def bench_codec(name: str, message) -> None:
    encode_us = best_us(lambda: encode(message), 20_000)
    frame = encode(message)
    stream = frame * FRAMES_PER_STREAM

    def whole():
        decoder = FrameDecoder()
        assert len(decoder.feed(stream)) == FRAMES_PER_STREAM

    single = [stream[i:i + 1] for i in range(len(stream))]

    def bytewise():
        decoder = FrameDecoder()
        feed = decoder.feed
        n = 0
        for b in single:
            n += len(feed(b))
        assert n == FRAMES_PER_STREAM

    whole_us = best_us(whole, 3) / FRAMES_PER_STREAM
    byte_us = best_us(bytewise, 1) / FRAMES_PER_STREAM
    print(f"{name:6s} {len(frame):3d} B  encode {encode_us:6.2f} us/frame   "
          f"decode whole {whole_us:6.2f} us/frame ({1e6 / whole_us:9,.0f} frames/s)   "
          f"byte-by-byte {byte_us:6.2f} us/frame ({1e6 / byte_us:9,.0f} frames/s)")


def bench_pty_latency(samples: int = 2000) -> None:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "rig"
        os.symlink(os.ttyname(slave), path)
        link = Link(str(path), link_lost_after_s=5.0)
        identify = Identify(PROTOCOL_VERSION, SCHEMA_HASH, 1, 0.0025, 40, 40, 0.6, 6.0, 0.1, 200.0)
        decoder = FrameDecoder()
        for _ in range(1000):  # handshake: answer HELLO
            link.poll()
            if select.select([master], [], [], 0.001)[0]:
                if any(isinstance(m, Hello) for m in decoder.feed(os.read(master, 4096))):
                    os.write(master, encode(identify))
            if link.state == "ready":
                break
        assert link.state == "ready", "handshake over the pty failed"
        latencies = []
        seq = 1
        for _ in range(samples):
            frame = encode(BALL, seq=seq)
            seq += 1
            t0 = time.perf_counter()
            os.write(master, frame)
            got = []
            for _ in range(100_000):  # busy-poll, bounded
                got = link.poll()
                if got:
                    break
            latencies.append(time.perf_counter() - t0)
            assert isinstance(got[0], Ball)
            if select.select([master], [], [], 0)[0]:
                os.read(master, 4096)  # keepalives from the link
        link.close()
    os.close(master)
    os.close(slave)
    latencies.sort()
    us = [x * 1e6 for x in latencies]
    p99 = us[int(0.99 * (len(us) - 1))]
    print(f"pty    BALL frame written on the master -> Ball from link.poll(): "
          f"median {statistics.median(us):.1f} us, p99 {p99:.1f} us, max {us[-1]:.1f} us "
          f"({samples} frames, seq gaps {link.counters.seq_gaps})")


def main() -> int:
    print(f"python {sys.version.split()[0]}, best of {REPEATS} repeats, "
          f"{FRAMES_PER_STREAM} frames per decoded stream")
    bench_codec("BALL", BALL)
    bench_codec("SERVO", SERVO)
    bench_pty_latency()
    return 0


if __name__ == "__main__":
    sys.exit(main())
