"""Browsers on a laptop, for the health endpoint: N clients asking its routes, run as a process of its own.

    python3 bench/http_clients.py URL SECONDS N [--abab] [--pests] [--nice K]

With N > 1 the clients ask in rounds, all N at once, every 100 ms (a status page asks about five
times a second); one client asks back to back. --abab: ask only in odd wall-clock half-seconds
(the bench compares the tracking rate of those with the quiet ones). --pests: meanwhile send
malformed requests and keep connections that ask for the view and never read. Prints one JSON
line: {"codes": {status: count}, "ms": {route: [answer ms, ...]}}. Used by bench/bench_health.py
and tests/test_health.py.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request

PATHS = ["/healthz", "/status", "/metrics", "/", "/view.jpg"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("seconds", type=float)
    ap.add_argument("n", type=int)
    ap.add_argument("--abab", action="store_true")
    ap.add_argument("--pests", action="store_true")
    ap.add_argument("--nice", type=int, default=0)
    args = ap.parse_args()
    if args.nice:
        os.nice(args.nice)
    port = int(args.url.rsplit(":", 1)[1])
    ms: dict[str, list[float]] = {p: [] for p in PATHS}
    codes: dict[str, int] = {}
    lock = threading.Lock()
    end = time.time() + args.seconds
    rounds = threading.Barrier(args.n, timeout=30) if args.n > 1 else None

    def ask(path: str) -> None:
        t0 = time.perf_counter()
        try:
            with urllib.request.urlopen(args.url + path, timeout=10) as r:
                r.read()
                code: object = r.status
        except urllib.error.HTTPError as e:
            code = e.code
        except OSError as e:
            code = type(e).__name__
        with lock:
            ms[path].append((time.perf_counter() - t0) * 1e3)
            codes[str(code)] = codes.get(str(code), 0) + 1

    def client(i: int) -> None:
        k = i
        try:
            while time.time() < end:
                if args.abab and int(time.time() * 2) % 2 == 0:
                    time.sleep(0.01)
                    continue
                if rounds is not None:
                    rounds.wait()
                    time.sleep(max(0.0, 0.1 - time.time() % 0.1))
                ask(PATHS[k % len(PATHS)])
                k += 1
        except threading.BrokenBarrierError:
            return
        if rounds is not None:
            rounds.abort()  # the others may be waiting for this one

    def pest() -> None:
        kept: list[socket.socket] = []
        while time.time() < end:
            for data in (b"garbage\r\n\r\n", b"POST / HTTP/1.1\r\n\r\n", b"GET /" + b"x" * 9000):
                try:
                    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
                        s.sendall(data)
                        s.recv(100)
                except OSError:
                    pass
            s = socket.create_connection(("127.0.0.1", port))
            s.sendall(b"GET /view.jpg HTTP/1.1\r\n\r\n")  # and never read
            kept.append(s)
            if len(kept) > 6:
                kept.pop(0).close()
            time.sleep(0.2)
        for s in kept:
            s.close()

    threads = [threading.Thread(target=client, args=(i,)) for i in range(args.n)]
    if args.pests:
        threads.append(threading.Thread(target=pest))
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(json.dumps({"codes": codes, "ms": ms}))


if __name__ == "__main__":
    main()
