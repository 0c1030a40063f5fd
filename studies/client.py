#!/usr/bin/python3
"""A client for `silodyn serve` (the API is schemas/openapi.yaml), Python standard library only.

As a script:

    python3 studies/client.py STUDY.json -o OUT.h5 [--url http://127.0.0.1:8080]
                              [--token-file F] [--poll-s 1] [--timeout-s N]

submits the study, follows it (progress on stderr), saves the results file (streamed into a
temporary file beside OUT.h5, renamed into place when complete) and prints the summary table
on stdout. The submission carries an Idempotency-Key derived from the file's bytes, so running
the same command again (after a lost connection, a Ctrl-C, a timeout) follows the same study
instead of starting a new one; change the file (its name, say) to run it again.

Exit codes, as `silodyn run`: 0 every case ok; 1 some case failed or was cancelled (the file is
still saved when the server wrote one); 2 bad usage or the server refused the study (its code,
message and problems are printed); 3 anything else (connection, token, server error, no result,
--timeout-s reached: the study goes on on the server).

As a module (studies/ on sys.path):

    import client
    st = client.submit(Path("STUDY.json").read_bytes(), url="http://127.0.0.1:8080", token=None)
    st = client.wait(st["id"], url=..., on_progress=lambda st: print(st["cases_finished"]))
    client.download(st["id"], "OUT.h5", url=...)
    client.summary(st["id"], url=...)      # the JSON of `silodyn inspect --json`

Every function raises ApiError for an HTTP error answer (status, code, message, problems,
limits) and urllib.error.URLError when the server cannot be reached.
"""
import argparse
import hashlib
import json
import math
import os
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

DEFAULT_URL = "http://127.0.0.1:8080"
FINISHED = ("done", "failed", "cancelled")
CHUNK = 1 << 20

EXIT_OK, EXIT_CASES_FAILED, EXIT_REFUSED, EXIT_ERROR = 0, 1, 2, 3


class ApiError(Exception):
    """An HTTP error answer of the service: status, and the body's code / message / problems."""

    def __init__(self, status, code, message, problems=None, limits=None, headers=None):
        self.status = status
        self.code = code
        self.message = message
        self.problems = problems or []
        self.limits = limits
        self.headers = headers or {}
        super().__init__(self.describe())

    def describe(self):
        lines = [f"HTTP {self.status} {self.code}: {self.message}"]
        for p in self.problems:
            lines.append(f"  {p.get('pointer', '')}: found {p.get('found', '?')} (allowed: {p.get('allowed', '?')})")
        for what, lim in (self.limits or {}).items():
            if isinstance(lim, dict):
                lines.append(f"  {what}: {lim.get('found')} (allowed: at most {lim.get('allowed')})")
        return "\n".join(lines)


def _api_error(e):
    """An ApiError from a urllib HTTPError (the body read, JSON or not)."""
    raw = e.read() or b""
    try:
        body = json.loads(raw)
    except ValueError:
        body = None
    if not isinstance(body, dict):
        text = raw.decode("utf-8", "replace").strip()[:500]
        return ApiError(e.code, "http_error", text or e.reason or "no body", headers=dict(e.headers or {}))
    return ApiError(e.code, str(body.get("code", "http_error")), str(body.get("message", "")),
                    body.get("problems"), body.get("limits"), dict(e.headers or {}))


def _request(method, url, path, token=None, body=None, headers=None, timeout=60):
    """An open response (the caller reads and closes it); HTTP errors raise ApiError."""
    h = {"Accept": "application/json"}
    if token:
        h["Authorization"] = f"Bearer {token}"
    h.update(headers or {})
    req = urllib.request.Request(url.rstrip("/") + path, data=body, method=method, headers=h)
    try:
        return urllib.request.urlopen(req, timeout=timeout)
    except urllib.error.HTTPError as e:
        with e:
            raise _api_error(e) from None


def _json(method, url, path, token=None, body=None, headers=None, timeout=60):
    with _request(method, url, path, token, body, headers, timeout) as r:
        raw = r.read()
        return (json.loads(raw) if raw else None), r.headers


def study_bytes(study):
    """The body to send: a path, bytes, a JSON string or a dict."""
    if isinstance(study, (bytes, bytearray)):
        return bytes(study)
    if isinstance(study, Path):
        return study.read_bytes()
    if isinstance(study, dict):
        return json.dumps(study).encode()
    if isinstance(study, str):
        return study.encode()
    raise TypeError(f"a study is a Path, bytes, str or dict, not {type(study).__name__}")


def idempotency_key(body):
    """The key derived from the body's bytes: the same file is the same study."""
    return "sha256-" + hashlib.sha256(body).hexdigest()


def submit(study, url=DEFAULT_URL, token=None, key=None, retries=3, timeout=60):
    """POST /v1/studies. Returns the status object, plus "replayed": True when the server
    answered with the study an earlier submission of the same key and body made. Connection
    errors and 503 are retried (the same key makes a retry the same study)."""
    body = study_bytes(study)
    key = key or idempotency_key(body)
    headers = {"Content-Type": "application/json", "Idempotency-Key": key}
    for attempt in range(retries + 1):
        try:
            st, h = _json("POST", url, "/v1/studies", token, body, headers, timeout)
            st["replayed"] = (h.get("Idempotent-Replayed", "") or "").lower() == "true"
            return st
        except ApiError as e:
            if e.status != 503 or attempt == retries:
                raise
        except urllib.error.URLError:
            if attempt == retries:
                raise
        time.sleep(2 ** attempt)


def status(study_id, url=DEFAULT_URL, token=None, timeout=60):
    """GET /v1/studies/<id>: the status object (with its cases)."""
    return _json("GET", url, f"/v1/studies/{study_id}", token, timeout=timeout)[0]


def list_studies(url=DEFAULT_URL, token=None, limit=50, before=None, timeout=60):
    """GET /v1/studies: {"studies": [...], "next": link or None}, newest first."""
    q = {"limit": limit}
    if before:
        q["before"] = before
    return _json("GET", url, "/v1/studies?" + urllib.parse.urlencode(q), token, timeout=timeout)[0]


def cancel(study_id, url=DEFAULT_URL, token=None, timeout=60):
    """DELETE /v1/studies/<id>: cancels a queued or running study (returns its status), deletes
    a finished one (returns None)."""
    return _json("DELETE", url, f"/v1/studies/{study_id}", token, timeout=timeout)[0]


def summary(study_id, url=DEFAULT_URL, token=None, timeout=60):
    """GET /v1/studies/<id>/summary: the JSON of `silodyn inspect --json`."""
    return _json("GET", url, f"/v1/studies/{study_id}/summary", token, timeout=timeout)[0]


def wait(study_id, url=DEFAULT_URL, token=None, poll_s=1.0, timeout_s=None, on_progress=None):
    """Polls the status until the study is done, failed or cancelled and returns it.
    on_progress(status) is called after every poll. The server being unreachable for a while
    (a restart) is waited out; TimeoutError after timeout_s seconds."""
    start = time.monotonic()
    unreachable = None
    while True:
        try:
            st = status(study_id, url, token, timeout=max(10.0, poll_s * 5))
            unreachable = None
            if on_progress:
                on_progress(st)
            if st["state"] in FINISHED:
                return st
        except urllib.error.URLError as e:
            if unreachable is None:
                unreachable = time.monotonic()
                print(f"client: {url} does not answer ({e.reason}); retrying", file=sys.stderr)
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            raise TimeoutError(f"study {study_id} not finished after {timeout_s:g} s")
        time.sleep(poll_s)


def download(study_id, out, url=DEFAULT_URL, token=None, timeout=300):
    """GET /v1/studies/<id>/result into `out`: streamed into a temporary file in the same
    directory, renamed into place once complete (a file under the final name is always
    whole). Returns the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with _request("GET", url, f"/v1/studies/{study_id}/result", token,
                  headers={"Accept": "application/x-hdf5"}, timeout=timeout) as r:
        expected = r.headers.get("Content-Length")
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".part")
        try:
            n = 0
            with os.fdopen(fd, "wb") as f:
                while True:
                    chunk = r.read(CHUNK)
                    if not chunk:
                        break
                    f.write(chunk)
                    n += len(chunk)
                f.flush()
                os.fsync(f.fileno())
            if expected is not None and int(expected) != n:
                raise OSError(f"result of {study_id}: {n} bytes received, {expected} announced")
            os.chmod(tmp, 0o666 & ~_umask())  # (mkstemp made it 0600; a saved file gets the usual mode)
            os.replace(tmp, out)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
    return out


# ----------------------------------------------------------------------------------------------
# The script
# ----------------------------------------------------------------------------------------------
def progress_text(st):
    text = (f"{st['name']} {st['id']}: {st['state']}, {st['cases_finished']}/{st['case_count']} cases"
            + (f", {st['cases_failed']} failed" if st.get("cases_failed") else "")
            + (f", {st['cases_refused']} refused" if st.get("cases_refused") else ""))
    running = [c for c in st.get("cases", []) if c.get("state") == "running"]
    if running:
        text += " | " + ", ".join(f"{c['name']} t={c['simulated_s']:.2f}/{c['end_s']:g} s" for c in running[:3])
        if len(running) > 3:
            text += f" (+{len(running) - 3})"
    return text


class ProgressPrinter:
    """A live line on a terminal; otherwise a line whenever the state or the count changes."""

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.tty = stream.isatty()
        self.last = None

    def __call__(self, st):
        if self.tty:
            self.stream.write("\r\033[K" + progress_text(st)[:200])
            self.stream.flush()
            return
        key = (st["state"], st["cases_finished"], st.get("cases_failed"), st.get("cases_refused"))
        if key != self.last:
            self.last = key
            print(progress_text(st), file=self.stream, flush=True)

    def finish(self):
        if self.tty:
            self.stream.write("\r\033[K")
            self.stream.flush()


def fmt(v):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.5g}"


def print_table(s, out=sys.stdout):
    """The summary JSON (silodyn inspect --json) as the table `silodyn inspect` prints, with the metric
    columns in the order the JSON holds them (alphabetical; `inspect` keeps the study's order)."""
    cases = s.get("cases", [])
    metrics, units = [], {}
    for c in cases:
        for name, m in c.get("metrics", {}).items():
            if name not in units:
                metrics.append(name)
                units[name] = m.get("units", "")
    w = max([4] + [len(c["name"]) for c in cases])
    cols = [f"{m} [{units[m]}]" for m in metrics]
    print(f"study {s.get('study')}: {len(cases)} of {s.get('case_count')} cases", file=out)
    print(f"{'case':<{w}}  {'status':<10} {'wall_s':>8}" + "".join(f"  {c:>{max(10, len(c))}}" for c in cols), file=out)
    for c in cases:
        row = f"{c['name']:<{w}}  {c['status']:<10} {c.get('wall_time_s', 0):8.2f}"
        for m, col in zip(metrics, cols):
            row += f"  {fmt(c.get('metrics', {}).get(m, {}).get('value')):>{max(10, len(col))}}"
        print(row, file=out)
        if c.get("error"):
            print(f"    {c['error']}", file=out)


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def main(argv=None):
    ap = argparse.ArgumentParser(description="Run a study on a silodyn server: submit, follow, "
                                 "save the results file, print the summary table.")
    ap.add_argument("study", type=Path, help="the study file (schemas/study.md)")
    ap.add_argument("-o", "--output", type=Path, required=True, help="where to save the results file (HDF5)")
    ap.add_argument("--url", default=DEFAULT_URL, help=f"the server (default {DEFAULT_URL})")
    ap.add_argument("--token-file", type=Path, help="file holding the bearer token")
    ap.add_argument("--poll-s", type=float, default=1.0, help="seconds between status polls (default 1)")
    ap.add_argument("--timeout-s", type=float, help="give up waiting after this long (the study goes on)")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.poll_s) and 0 < args.poll_s <= 3600):
        ap.error(f"--poll-s: found {args.poll_s} (allowed: seconds in (0, 3600])")
    if args.timeout_s is not None and not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        ap.error(f"--timeout-s: found {args.timeout_s} (allowed: a positive number of seconds)")
    parsed = urllib.parse.urlsplit(args.url)
    if parsed.scheme not in ("http", "https") or not parsed.netloc:
        ap.error(f"--url: found {args.url!r} (allowed: http://HOST:PORT or https://HOST:PORT)")
    # where the file goes, checked before the study is submitted (not after it has run)
    if args.output.is_dir():
        ap.error(f"-o {args.output}: is a directory (allowed: a file path)")
    out_dir = args.output.parent if str(args.output.parent) else Path(".")
    if out_dir.exists() and not (out_dir.is_dir() and os.access(out_dir, os.W_OK | os.X_OK)):
        ap.error(f"-o {args.output}: cannot write in {out_dir}")

    try:
        body = args.study.read_bytes()
    except OSError as e:
        print(f"client: cannot read {args.study}: {e.strerror}", file=sys.stderr)
        return EXIT_REFUSED
    token = None
    if args.token_file:
        try:
            token = args.token_file.read_text().strip()
        except OSError as e:
            print(f"client: cannot read the token file {args.token_file}: {e.strerror}", file=sys.stderr)
            return EXIT_REFUSED

    st = None
    progress = ProgressPrinter()
    try:
        st = submit(body, args.url, token)
        sid = st["id"]
        print(f"client: {'following the study submitted before' if st['replayed'] else 'submitted'} "
              f"{sid} ({st['name']}, {st['case_count']} cases): {args.url}/v1/studies/{sid}", file=sys.stderr)
        st = wait(sid, args.url, token, args.poll_s, args.timeout_s, progress)
        progress.finish()
        print(f"client: {st['name']} {st['state']}" + (f": {st['error']}" if st.get("error") else ""),
              file=sys.stderr)
        try:
            download(sid, args.output, args.url, token)
        except ApiError as e:
            if e.code != "no_result":
                raise
            print(f"client: the study wrote no results file ({e.message})", file=sys.stderr)
            return EXIT_CASES_FAILED if st["state"] in ("failed", "cancelled") else EXIT_ERROR
        print_table(summary(sid, args.url, token))
        print(f"results: {args.output}")
        return EXIT_OK if st["state"] == "done" else EXIT_CASES_FAILED
    except ApiError as e:
        progress.finish()
        print(f"client: the server answered {e.describe()}", file=sys.stderr)
        refused = e.code in ("malformed_json", "invalid_study", "over_budget", "payload_too_large",
                             "unsupported_media_type", "idempotency_key_reused", "bad_idempotency_key")
        return EXIT_REFUSED if refused else EXIT_ERROR
    except urllib.error.URLError as e:
        progress.finish()
        print(f"client: cannot reach {args.url}: {e.reason}", file=sys.stderr)
        return EXIT_ERROR
    except TimeoutError as e:
        progress.finish()
        print(f"client: {e}; it goes on on the server (run the same command again to follow it)", file=sys.stderr)
        return EXIT_ERROR
    except OSError as e:
        progress.finish()
        print(f"client: {e}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        progress.finish()
        if st and st.get("id"):
            print(f"client: interrupted; the study goes on on the server ({args.url}/v1/studies/{st['id']}; "
                  "DELETE it to cancel)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
