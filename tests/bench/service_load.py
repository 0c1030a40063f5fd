#!/usr/bin/python3
"""Load benchmark of `silodyn serve` (not a test): status and list requests while studies run.

    /usr/bin/python3 tests/bench/service_load.py [--bin build/bin/silodyn] [--clients 50]
        [--requests 40] [--study studies/quick_braking.json] [--studies 2] [--http-threads N]
        [--keep-tmp]

Starts a server on 127.0.0.1:0 with a fresh data directory (and SILODYN_CACHE_DIR) in a
temporary directory, submits --studies copies of the study (renamed, so they are different
studies; one worker runs them one after the other), waits until the first is running, then
starts --clients threads at once, each making --requests requests alternating
GET /v1/studies/<id> (over the submitted ids) and GET /v1/studies?limit=50, one connection per
request. Prints ONE JSON line on stdout: the request counts, errors (anything but 200, and
connection failures; must be 0), per route n / p50 / p99 / max latency in milliseconds, the
request rate, and the studies' states during and after the load. Progress goes to stderr.
`over_900ms` counts requests slower than 0.9 s: about 1 s is a TCP SYN retransmission, i.e. a
connection the server's listen backlog had no room for (not time spent serving it).
Exit 0 when there were no errors, 1 otherwise, 2 on bad usage or a server that did not start.
"""
import argparse
import http.client
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def percentile(sorted_values, q):
    """Nearest-rank percentile of an ascending list."""
    if not sorted_values:
        return None
    k = max(0, min(len(sorted_values) - 1, math.ceil(q / 100.0 * len(sorted_values)) - 1))
    return sorted_values[k]


def get(host, port, path, timeout):
    conn = http.client.HTTPConnection(host, port, timeout=timeout)
    try:
        conn.request("GET", path)
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bin", type=Path, default=Path(os.environ.get("SILODYN_BIN", ROOT / "build/bin/silodyn")))
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--requests", type=int, default=40, help="requests per client")
    ap.add_argument("--study", type=Path, default=ROOT / "studies/quick_braking.json")
    ap.add_argument("--studies", type=int, default=2, help="copies of the study submitted")
    ap.add_argument("--http-threads", type=int, help="passed to silodyn serve")
    ap.add_argument("--timeout-s", type=float, default=30, help="per request")
    ap.add_argument("--keep-tmp", action="store_true")
    args = ap.parse_args(argv)
    if args.clients < 1 or args.requests < 1 or args.studies < 1:
        ap.error("--clients, --requests and --studies must be positive")
    if not (args.bin.is_file() and os.access(args.bin, os.X_OK)):
        print(f"service_load.py: {args.bin} is not an executable (build it, or pass --bin)", file=sys.stderr)
        return 2
    study = json.loads(args.study.read_text())

    tmp = Path(tempfile.mkdtemp(prefix="silodyn_service_load_"))
    env = dict(os.environ, SILODYN_CACHE_DIR=str(tmp / "cache"))
    cmd = [str(args.bin), "serve", "--data", str(tmp / "data"), "--bind", "127.0.0.1:0"]
    if args.http_threads:
        cmd += ["--http-threads", str(args.http_threads)]
    log = open(tmp / "server.log", "wb")
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL, env=env)
    try:
        line = server.stdout.readline().decode(errors="replace")
        m = re.match(r"^silodyn serve: listening on http://(\[[^\]]+\]|[^:/\s]+):(\d+) ", line)
        if not m:
            print(f"service_load.py: the server did not start (first line {line!r}); log {tmp / 'server.log'}",
                  file=sys.stderr)
            args.keep_tmp = True
            return 2
        threading.Thread(target=server.stdout.read, daemon=True).start()  # drain
        host, port = m.group(1).strip("[]"), int(m.group(2))

        ids = []
        for i in range(args.studies):
            body = json.dumps(dict(study, name=f"{study['name']}-load-{i + 1}")).encode()
            conn = http.client.HTTPConnection(host, port, timeout=args.timeout_s)
            conn.request("POST", "/v1/studies", body=body, headers={"Content-Type": "application/json"})
            r = conn.getresponse()
            answer = r.read()
            conn.close()
            if r.status != 202:
                print(f"service_load.py: submission refused: HTTP {r.status} {answer[:500]!r}", file=sys.stderr)
                return 2
            ids.append(json.loads(answer)["id"])

        def states():
            return [json.loads(get(host, port, f"/v1/studies/{i}", args.timeout_s)[1])["state"] for i in ids]

        deadline = time.monotonic() + 60
        while "running" not in states() and time.monotonic() < deadline:
            time.sleep(0.05)
        states_before = states()
        print(f"service_load.py: studies {states_before}; {args.clients} clients x {args.requests} requests",
              file=sys.stderr)

        routes = {"GET /v1/studies/{id}": [], "GET /v1/studies?limit=50": []}
        errors, error_samples, lock = [0], [], threading.Lock()
        start = threading.Barrier(args.clients)

        def client(k):
            mine = {name: [] for name in routes}
            bad = []
            start.wait()
            for j in range(args.requests):
                if (j + k) % 2 == 0:
                    name, path = "GET /v1/studies/{id}", f"/v1/studies/{ids[(j // 2 + k) % len(ids)]}"
                else:
                    name, path = "GET /v1/studies?limit=50", "/v1/studies?limit=50"
                t0 = time.perf_counter()
                try:
                    status, _ = get(host, port, path, args.timeout_s)
                    if status != 200:
                        bad.append(f"{path}: HTTP {status}")
                except (OSError, http.client.HTTPException) as e:
                    bad.append(f"{path}: {type(e).__name__}: {e}")
                mine[name].append(time.perf_counter() - t0)
            with lock:
                for name, v in mine.items():
                    routes[name] += v
                errors[0] += len(bad)
                error_samples.extend(bad[: max(0, 5 - len(error_samples))])

        threads = [threading.Thread(target=client, args=(k,)) for k in range(args.clients)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
        states_after = states()

        out = {"clients": args.clients, "requests_per_client": args.requests,
               "requests": sum(len(v) for v in routes.values()), "errors": errors[0],
               "error_samples": error_samples, "wall_s": round(wall, 3),
               "requests_per_s": round(sum(len(v) for v in routes.values()) / wall, 1) if wall > 0 else None,
               "routes": {}, "studies": len(ids), "study_states_before": states_before,
               "study_states_after": states_after, "load_while_running": "running" in states_before,
               "cores": os.cpu_count()}
        for name, v in routes.items():
            v.sort()
            out["routes"][name] = {"n": len(v), "p50_ms": round(percentile(v, 50) * 1e3, 2),
                                   "p99_ms": round(percentile(v, 99) * 1e3, 2), "max_ms": round(v[-1] * 1e3, 2),
                                   "over_900ms": sum(1 for x in v if x > 0.9)}
        print(json.dumps(out), flush=True)
        return 0 if errors[0] == 0 else 1
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(20)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
        log.close()
        if args.keep_tmp:
            print(f"service_load.py: kept {tmp}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
