"""A UDP relay for the panel tests: `python -m tests.mocap_relay FROM_PORT TO_PORT`.

It receives what the simulator sends to 127.0.0.1:FROM_PORT (its motion capture) and drops it
until it gets SIGUSR1, then forwards every datagram to 127.0.0.1:TO_PORT (the daemon's mocap
port): the vehicle first has no motion capture at all, then the simulator's. A process of its
own, so a busy test process cannot starve the vehicle's mocap.
"""

from __future__ import annotations

import signal
import socket
import sys


def main() -> None:
    from_port, to_port = int(sys.argv[1]), int(sys.argv[2])
    on = False

    def switch_on(_signum, _frame) -> None:
        nonlocal on
        on = True

    signal.signal(signal.SIGUSR1, switch_on)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", from_port))
    print("relay up", flush=True)
    while True:
        try:
            data = sock.recv(65536)
        except InterruptedError:
            continue
        if on:
            sock.sendto(data, ("127.0.0.1", to_port))


if __name__ == "__main__":
    main()
