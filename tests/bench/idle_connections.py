#!/usr/bin/python3
"""How long /v1/health takes while N idle connections are open to `silodyn serve`.

Usage: tests/bench/idle_connections.py [--idle N] [--repeat K] [-- EXTRA serve ARGS]
Starts a server on a free loopback port with a temporary data directory, opens N TCP
connections that send nothing, then times K requests to /v1/health (one new connection
each, sequentially) and prints one JSON line: the times and their median. An idle connection
holds one connection thread for the keep-alive timeout (service/server/README.md), so the
figure follows --http-threads and that timeout. Environment: SILODYN (default
build/bin/silodyn under the repository root).
"""
import argparse
import http.client
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time

root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ap = argparse.ArgumentParser()
ap.add_argument("--idle", type=int, default=40)
ap.add_argument("--repeat", type=int, default=3)
ap.add_argument("extra", nargs="*", help="after --: passed to silodyn serve")
a = ap.parse_args()
binary = os.environ.get("SILODYN", os.path.join(root, "build", "bin", "silodyn"))
data = tempfile.mkdtemp(prefix="silodyn_idle_")
p = subprocess.Popen([binary, "serve", "--data", data, "--bind", "127.0.0.1:0", *a.extra],
                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
try:
    line = p.stdout.readline()  # "silodyn serve: listening on http://127.0.0.1:PORT (data DIR)"
    port = int(line.split("127.0.0.1:")[1].split()[0])
    times = []
    for _ in range(a.repeat):
        idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(a.idle)]
        time.sleep(0.2)
        t0 = time.monotonic()
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
        c.request("GET", "/v1/health")
        if c.getresponse().status != 200:
            sys.exit("idle_connections: /v1/health did not answer 200")
        times.append(time.monotonic() - t0)
        for s in idle:
            s.close()
        time.sleep(3)  # let the server drop the idle connections before the next round
    print(json.dumps({"bench": "idle_connections", "idle": a.idle, "serve_args": a.extra,
                      "health_s": [round(t, 3) for t in times], "health_s_median": round(statistics.median(times), 3)}))
finally:
    p.terminate()
    p.wait()
    shutil.rmtree(data, ignore_errors=True)
