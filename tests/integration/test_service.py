#!/usr/bin/python3
"""`silodyn serve` end to end: a real server process, real HTTP, real studies.

Runs with Debian's /usr/bin/python3 (h5py, numpy, jsonschema, yaml), unittest only. Like
tests/test_study_cli.py it needs SILODYN_BIN (the silodyn executable) and SILODYN_SOURCE_DIR
(the repository root, default: two levels up). Every server gets its own --data directory in a
temporary directory, binds 127.0.0.1:0 and is found through its first stdout line
(`silodyn serve: listening on http://HOST:PORT (data DIR)`); SILODYN_CACHE_DIR points at a
temporary directory too, so nothing touches ~/.cache. One server per test class.

Every answer of every server is also checked against schemas/openapi.yaml (the documented
status, media type, headers and body schema; error bodies: the code matches the status); a
test fails in its tearDown when an answer during it did not conform.

Classes: OpenApiDocument (the spec alone), Lifecycle (submit, follow, result, summary, list,
pagination, DELETE, the example client), BadInputs (the refusal corpus), Token (bearer token,
non-loopback binds), Restart (kill -9 and resume, SIGTERM). The studies are
tests/data/tiny_study.json (four small cases, one fails on purpose) and
studies/quick_braking.json (a few seconds). About 40 s on 2 cores.
"""
import http.client
import json
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import unittest
from pathlib import Path

import h5py
import jsonschema

sys.dont_write_bytecode = True

if not os.environ.get("SILODYN_BIN"):
    sys.exit("test_service.py: SILODYN_BIN is not set (the silodyn executable)")
BIN = Path(os.environ["SILODYN_BIN"]).resolve()
if not (BIN.is_file() and os.access(BIN, os.X_OK)):
    sys.exit(f"test_service.py: SILODYN_BIN={BIN} is not an executable file")
SOURCE = Path(os.environ.get("SILODYN_SOURCE_DIR", Path(__file__).resolve().parents[2])).resolve()
TINY = SOURCE / "tests" / "data" / "tiny_study.json"
QUICK = SOURCE / "studies" / "quick_braking.json"
CLIENT = SOURCE / "studies" / "client.py"
SPEC_PATH = SOURCE / "schemas" / "openapi.yaml"
STUDY_SCHEMA_PATH = SOURCE / "schemas" / "study.schema.json"
STUDY_SCHEMA = json.loads(STUDY_SCHEMA_PATH.read_text())

# The results-file comparison except the timing fields, shared with the CLI tests.
sys.path.insert(0, str(SOURCE / "tests"))
from test_study_cli import compare_files, text  # noqa: E402

try:
    import yaml
    SPEC = yaml.safe_load(SPEC_PATH.read_text())
    SPEC_ERROR = None
except ImportError:
    SPEC, SPEC_ERROR = None, "python3-yaml is not installed (Debian package python3-yaml; deploy/dev.sh setup)"
except Exception as e:  # a YAML error, an unreadable file
    SPEC, SPEC_ERROR = None, f"{SPEC_PATH} does not load: {e}"

TINY_CASES = ["granular", "rigid", "empty", "unsettled"]
FINISHED = ("done", "failed", "cancelled")
ID_RE = re.compile(r"^[0-9a-f]{24}$")
UTC_RE = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?Z$")
NO_SUCH_ID = "0123456789abcdef01234567"
# The contract's error codes and their HTTP statuses.
CODE_STATUS = {
    "malformed_json": 400, "invalid_study": 400, "bad_id": 400, "bad_query": 400,
    "bad_idempotency_key": 400, "unauthorized": 401, "study_not_found": 404, "not_found": 404,
    "no_result": 404, "method_not_allowed": 405, "not_finished": 409, "payload_too_large": 413,
    "unsupported_media_type": 415, "over_budget": 422, "idempotency_key_reused": 422,
    "internal": 500, "bad_request": 400, "length_required": 411, "range_not_satisfiable": 416,
    "http_error": None,  # any other status httplib answers itself (its message names it)
}
STATUS_KEYS = {"id", "name", "state", "submitted_utc", "started_utc", "finished_utc", "case_count",
               "cases_finished", "cases_failed", "cases_refused", "attempts", "error", "wall_time_s", "simulated_s",
               "links", "cases"}
CASE_KEYS = {"index", "name", "state", "simulated_s", "end_s", "wall_time_s", "error"}
# The summary (silodyn inspect --json) fields that measure the run, not the physics.
TIMING_SUMMARY_ROOT = {"created_utc"}
TIMING_SUMMARY_CASE = {"wall_time_s", "particle_steps_per_s"}
# A one-case study that runs in milliseconds (a truck without cargo braking from 5 m/s).
LIGHT = {"base": {"tank": {"preset": "box-2"}, "cargo": {"model": "none"},
                  "maneuver": {"type": "braking", "speed_m_s": 5}, "outputs": {"interval_s": 0.01}}}

TMP = None
ENV = None
_CLI = {}


def light_study(name):
    return json.dumps(dict(LIGHT, name=name)).encode()


def renamed(path, name):
    """The study file's JSON with another name (a different body, so a different study)."""
    d = json.loads(path.read_text())
    d["name"] = name
    return json.dumps(d).encode()


def silodyn(*args, timeout=120):
    return subprocess.run([str(BIN), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env=ENV, cwd=TMP, stdin=subprocess.DEVNULL)


def describe(r):
    return f"exit {r.returncode}\n--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}"


def cli_result(study):
    """The results file `silodyn run STUDY --no-cache` writes (run once per study)."""
    if study not in _CLI:
        out = TMP / "cli" / f"{study.stem}.h5"
        out.parent.mkdir(exist_ok=True)
        r = silodyn("run", study, "-o", out, "--progress", "none", "--no-cache")
        if not out.is_file():
            raise AssertionError(f"silodyn run {study.name} wrote no file: {describe(r)}")
        _CLI[study] = out
    return _CLI[study]


def cli_summary(study):
    r = silodyn("inspect", "--json", cli_result(study))
    return json.loads(r.stdout)


def without_timing(summary):
    s = {k: v for k, v in summary.items() if k not in TIMING_SUMMARY_ROOT}
    s["cases"] = [{k: v for k, v in c.items() if k not in TIMING_SUMMARY_CASE} for c in summary.get("cases", [])]
    return s


def setUpModule():
    global TMP, ENV
    TMP = Path(tempfile.mkdtemp(prefix="silodyn_service_test_"))
    ENV = dict(os.environ)
    ENV["SILODYN_CACHE_DIR"] = str(TMP / "env_cache")  # the server's bed cache is DIR/beds


def tearDownModule():
    for s in list(Server.running):
        s.kill()
    if TMP is not None and not os.environ.get("SILODYN_KEEP_TMP"):
        shutil.rmtree(TMP, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# The spec as a checker of every answer
# ---------------------------------------------------------------------------------------------
def spec_validator(schema):
    resolver = jsonschema.RefResolver(
        base_uri=SPEC_PATH.as_uri(), referrer=SPEC,
        store={STUDY_SCHEMA_PATH.as_uri(): STUDY_SCHEMA, STUDY_SCHEMA["$id"]: STUDY_SCHEMA})
    return jsonschema.Draft202012Validator(schema, resolver=resolver)


def deref(obj):
    """A spec object, following a local $ref (responses, headers, parameters)."""
    while isinstance(obj, dict) and "$ref" in obj and obj["$ref"].startswith("#/"):
        node = SPEC
        for part in obj["$ref"][2:].split("/"):
            node = node[part.replace("~1", "/").replace("~0", "~")]
        obj = node
    return obj


def schema_errors(schema, value):
    return [f"{'/'.join(map(str, e.absolute_path)) or '(root)'}: {e.message[:300]}"
            for e in spec_validator(schema).iter_errors(value)]


ROUTES = [(re.compile(r"^/v1/health$"), "/v1/health"), (re.compile(r"^/v1/schema$"), "/v1/schema"),
          (re.compile(r"^/v1/studies$"), "/v1/studies"), (re.compile(r"^/v1/studies/[^/]+$"), "/v1/studies/{id}"),
          (re.compile(r"^/v1/studies/[^/]+/result$"), "/v1/studies/{id}/result"),
          (re.compile(r"^/v1/studies/[^/]+/summary$"), "/v1/studies/{id}/summary")]


def route_of(path):
    path = path.split("?", 1)[0]
    for rx, template in ROUTES:
        if rx.match(path):
            return template
    return None


def spec_problems(method, path, resp):
    """How an answer departs from schemas/openapi.yaml (and the contract's error rules)."""
    out = []
    ctype = (resp.header("Content-Type") or "").split(";")[0].strip().lower()
    if resp.status >= 400:
        body = resp.json_or_none()
        if ctype != "application/json" or not isinstance(body, dict):
            out.append(f"an error answer that is not a JSON object (Content-Type {ctype!r}, body {resp.body[:200]!r})")
        else:
            code = body.get("code")
            if code != "http_error" and CODE_STATUS.get(code) != resp.status:
                out.append(f"error code {code!r} with HTTP {resp.status} (the contract: {CODE_STATUS.get(code)})")
            if SPEC is not None:
                out += [f"error body {e}" for e in schema_errors({"$ref": "#/components/schemas/Error"}, body)]
        if resp.status == 401 and not (resp.header("WWW-Authenticate") or "").startswith("Bearer"):
            out.append(f"401 without WWW-Authenticate: Bearer (got {resp.header('WWW-Authenticate')!r})")
        if resp.status == 405 and not resp.header("Allow"):
            out.append("405 without an Allow header")
    template = route_of(path)
    if SPEC is None or template is None:
        return out
    op = SPEC["paths"][template].get(method.lower())
    if op is None:
        if resp.status < 400:
            out.append(f"{resp.status} for a method the spec does not have")
        return out
    documented = op["responses"].get(str(resp.status))
    if documented is None:
        if resp.status < 400 or "default" not in op["responses"]:
            out.append(f"HTTP {resp.status} is not documented for {method} {template}")
            return out
        documented = op["responses"]["default"]
    documented = deref(documented)
    content = documented.get("content")
    if not content:
        if resp.body:
            out.append(f"a body ({len(resp.body)} bytes) on an answer documented without one")
    elif ctype not in content:
        out.append(f"Content-Type {ctype!r}, documented: {sorted(content)}")
    elif ctype.endswith("json") and "schema" in content[ctype]:
        body = resp.json_or_none()
        if body is None and resp.body.strip() != b"null":
            out.append(f"a {ctype} body that is not JSON: {resp.body[:200]!r}")
        else:
            out += [f"body {e}" for e in schema_errors(content[ctype]["schema"], body)]
    for name, h in documented.get("headers", {}).items():
        h = deref(h)
        value = resp.header(name)
        if value is None:
            if h.get("required"):
                out.append(f"no {name} header")
        elif "schema" in h:
            out += [f"header {name}: {e}" for e in schema_errors(h["schema"], value)]
    return out


def current_umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ---------------------------------------------------------------------------------------------
# A server process and HTTP
# ---------------------------------------------------------------------------------------------
class Response:
    def __init__(self, status, reason, headers, body, elapsed):
        self.status, self.reason, self.headers, self.body, self.elapsed = status, reason, headers, body, elapsed

    def header(self, name):
        return self.headers.get(name)

    def json_or_none(self):
        try:
            return json.loads(self.body)
        except ValueError:
            return None

    def json(self):
        try:
            return json.loads(self.body)
        except ValueError:
            raise AssertionError(f"HTTP {self.status}: not JSON: {self.body[:500]!r}") from None

    def __repr__(self):
        return f"HTTP {self.status} {self.reason} {dict(self.headers)} {self.body[:800]!r}"


DEFAULT = object()


class Server:
    running = set()
    count = 0

    def __init__(self, label, *args, data=None, bind="127.0.0.1:0", token=None, start_timeout=30):
        Server.count += 1
        self.label = label
        self.data = Path(data) if data else TMP / f"data_{label}"
        self.token = token
        self.violations = []  # spec departures seen, deduplicated
        self.reported = 0
        self.log_path = TMP / f"server_{Server.count:02d}_{label}.log"
        self.log = open(self.log_path, "wb")
        self.cmd = [str(BIN), "serve", "--data", str(self.data), "--bind", bind, *map(str, args)]
        self.p = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL,
                                  env=ENV, cwd=TMP)
        Server.running.add(self)
        lines = queue.Queue()
        self.stdout_rest = []

        def read():
            first = True
            for raw in self.p.stdout:
                line = raw.decode("utf-8", "replace")
                if first:
                    lines.put(line)
                    first = False
                else:
                    self.stdout_rest.append(line)
            if first:
                lines.put(None)

        self.reader = threading.Thread(target=read, daemon=True)
        self.reader.start()
        try:
            line = lines.get(timeout=start_timeout)
        except queue.Empty:
            line = "(nothing)"
        m = re.match(r"^silodyn serve: listening on http://(\[[^\]]+\]|[^:/\s]+):(\d+) \(data (.*)\)\s*$", line or "")
        if not m:
            self.kill()
            raise AssertionError(f"{' '.join(self.cmd)}: first stdout line {line!r}, expected "
                                 f"'silodyn serve: listening on http://HOST:PORT (data DIR)'\n{self.log_text()}")
        self.host = m.group(1).strip("[]")
        self.port = int(m.group(2))
        self.url = f"http://{m.group(1)}:{self.port}"
        self.listed_data = m.group(3)

    def log_text(self, tail=4000):
        if not self.log.closed:
            self.log.flush()
        return "--- server stderr\n" + self.log_path.read_text(errors="replace")[-tail:]

    def request(self, method, path, body=None, headers=None, token=DEFAULT, timeout=30):
        h = dict(headers or {})
        tok = self.token if token is DEFAULT else token
        if tok is not None and "Authorization" not in h:
            h["Authorization"] = f"Bearer {tok}"
        conn = http.client.HTTPConnection(self.host, self.port, timeout=timeout)
        t0 = time.monotonic()
        try:
            conn.request(method, path, body=body, headers=h)
            r = conn.getresponse()
            resp = Response(r.status, r.reason, r.headers, r.read(), time.monotonic() - t0)
        finally:
            conn.close()
        for problem in spec_problems(method, path, resp):
            v = f"{method} {path} -> {resp.status}: {problem}"
            if v not in self.violations:
                self.violations.append(v)
        return resp

    def get(self, path, **kw):
        return self.request("GET", path, **kw)

    def submit(self, body, key=None, content_type="application/json", headers=None, **kw):
        h = dict(headers or {})
        if content_type is not None:
            h["Content-Type"] = content_type
        if key is not None:
            h["Idempotency-Key"] = key
        return self.request("POST", "/v1/studies", body=body, headers=h, **kw)

    def submit_ok(self, body, key=None):
        r = self.submit(body, key)
        if r.status != 202:
            raise AssertionError(f"submission refused: {r!r}")
        return r.json()["id"]

    def status(self, sid):
        r = self.get(f"/v1/studies/{sid}")
        if r.status != 200:
            raise AssertionError(f"GET /v1/studies/{sid}: {r!r}")
        return r.json()

    def wait(self, sid, pred=lambda st: st["state"] in FINISHED, timeout=90, poll=0.05, what="finished"):
        deadline = time.monotonic() + timeout
        while True:
            st = self.status(sid)
            if pred(st):
                return st
            if time.monotonic() > deadline:
                raise AssertionError(f"study {sid} not {what} after {timeout} s: {json.dumps(st)[:1500]}\n"
                                     + self.log_text())
            time.sleep(poll)

    def raw_partial_post(self, path, headers, declared, sent, timeout=10):
        """POST with Content-Length `declared` but only `sent` body bytes sent: the answer
        (status, headers, body) and how long it took, or (None, error text, elapsed)."""
        s = socket.create_connection((self.host, self.port), timeout=timeout)
        t0 = time.monotonic()
        try:
            head = f"POST {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\nContent-Length: {declared}\r\n"
            head += "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n"
            s.sendall(head.encode("latin-1") + b"{" + b" " * (sent - 1))
            r = http.client.HTTPResponse(s)
            try:
                r.begin()
                body = r.read()
            except (OSError, http.client.HTTPException) as e:
                return None, f"{type(e).__name__}: {e}", time.monotonic() - t0
            resp = Response(r.status, r.reason, r.headers, body, time.monotonic() - t0)
            for problem in spec_problems("POST", path, resp):
                v = f"POST {path} (partial body) -> {resp.status}: {problem}"
                if v not in self.violations:
                    self.violations.append(v)
            return resp, None, resp.elapsed
        finally:
            s.close()

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
        try:
            self.p.wait(10)
        except subprocess.TimeoutExpired:
            pass
        Server.running.discard(self)
        self.reader.join(5)
        if not self.reader.is_alive():
            self.p.stdout.close()
        if not self.log.closed:
            self.log.close()

    def stop(self, timeout=20):
        """SIGTERM; returns (exit code or None if it did not exit, seconds)."""
        t0 = time.monotonic()
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
        try:
            code = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            code = None
        took = time.monotonic() - t0
        self.kill()
        return code, took


class ServerTest(unittest.TestCase):
    """Every answer a test's server gave during the test conforms to the spec."""
    server = None

    def tearDown(self):
        s = type(self).server
        if s is None:
            return
        new = s.violations[s.reported:]
        s.reported = len(s.violations)
        if new:
            self.fail("answers that depart from schemas/openapi.yaml:\n  " + "\n  ".join(new[:30]))

    @classmethod
    def tearDownClass(cls):
        if cls.server is not None:
            cls.server.stop()

    def assertError(self, resp, status, code, msg=""):
        self.assertEqual(resp.status, status, f"{msg}: {resp!r}")
        self.assertEqual((resp.json_or_none() or {}).get("code"), code, f"{msg}: {resp!r}")


# ---------------------------------------------------------------------------------------------
# 1. The OpenAPI document
# ---------------------------------------------------------------------------------------------
REF = {"type": "object", "required": ["$ref"], "additionalProperties": False,
       "properties": {"$ref": {"type": "string"}, "summary": {"type": "string"}, "description": {"type": "string"}}}
STR = {"type": "string"}
EXT = {"^x-": {}}


def or_ref(name):
    return {"oneOf": [{"$ref": "#/$defs/ref"}, {"$ref": f"#/$defs/{name}"}]}


def map_of(s):
    return {"type": "object", "additionalProperties": s}


# The structure of an OpenAPI 3.1 document (the parts this API uses, every key checked), as a
# JSON Schema. Schema objects are checked separately, as JSON Schema 2020-12.
OPENAPI_31_STRUCTURE = {
    "type": "object",
    "required": ["openapi", "info", "paths"],
    "additionalProperties": False, "patternProperties": EXT,
    "properties": {
        "openapi": {"type": "string", "pattern": r"^3\.1\.\d+$"},
        "jsonSchemaDialect": STR,
        "info": {"type": "object", "required": ["title", "version"], "additionalProperties": False,
                 "patternProperties": EXT,
                 "properties": {"title": STR, "version": STR, "summary": STR, "description": STR,
                                "termsOfService": STR, "contact": {"type": "object"},
                                "license": {"type": "object", "required": ["name"]}}},
        "servers": {"type": "array", "items": {"$ref": "#/$defs/server"}},
        "security": {"$ref": "#/$defs/security"},
        "tags": {"type": "array", "items": {"type": "object", "required": ["name"], "additionalProperties": False,
                                            "properties": {"name": STR, "description": STR}}},
        "paths": {"type": "object", "additionalProperties": False, "patternProperties": {
            "^/": {"$ref": "#/$defs/pathItem"}, **EXT}},
        "components": {"type": "object", "additionalProperties": False, "patternProperties": EXT, "properties": {
            "schemas": map_of({"type": ["object", "boolean"]}),
            "parameters": map_of(or_ref("parameter")),
            "headers": map_of(or_ref("header")),
            "responses": map_of(or_ref("response")),
            "requestBodies": map_of(or_ref("requestBody")),
            "securitySchemes": map_of(or_ref("securityScheme")),
            "examples": map_of({"type": "object"})}},
        "webhooks": {"type": "object"},
        "externalDocs": {"type": "object", "required": ["url"]},
    },
    "$defs": {
        "ref": REF,
        "server": {"type": "object", "required": ["url"], "additionalProperties": False,
                   "properties": {"url": STR, "description": STR, "variables": {"type": "object"}}},
        "security": {"type": "array", "items": map_of({"type": "array", "items": STR})},
        "pathItem": {"type": "object", "additionalProperties": False, "patternProperties": EXT, "properties": {
            "summary": STR, "description": STR, "servers": {"type": "array"},
            "parameters": {"type": "array", "items": or_ref("parameter")},
            **{m: {"$ref": "#/$defs/operation"} for m in
               ("get", "put", "post", "delete", "options", "head", "patch", "trace")}}},
        "operation": {"type": "object", "required": ["responses"], "additionalProperties": False,
                      "patternProperties": EXT, "properties": {
                          "tags": {"type": "array", "items": STR}, "summary": STR, "description": STR,
                          "operationId": STR, "parameters": {"type": "array", "items": or_ref("parameter")},
                          "requestBody": or_ref("requestBody"), "responses": {"$ref": "#/$defs/responses"},
                          "security": {"$ref": "#/$defs/security"}, "deprecated": {"type": "boolean"},
                          "servers": {"type": "array"}, "callbacks": {"type": "object"},
                          "externalDocs": {"type": "object"}}},
        "responses": {"type": "object", "minProperties": 1, "additionalProperties": False, "patternProperties": {
            "^([1-5][0-9][0-9]|[1-5]XX|default)$": or_ref("response"), **EXT}},
        "response": {"type": "object", "required": ["description"], "additionalProperties": False,
                     "patternProperties": EXT, "properties": {
                         "description": STR, "headers": map_of(or_ref("header")),
                         "content": map_of({"$ref": "#/$defs/mediaType"}), "links": {"type": "object"}}},
        "mediaType": {"type": "object", "additionalProperties": False, "patternProperties": EXT, "properties": {
            "schema": {"type": ["object", "boolean"]}, "example": {}, "examples": {"type": "object"},
            "encoding": {"type": "object"}}},
        "parameter": {"type": "object", "required": ["name", "in"], "additionalProperties": False,
                      "patternProperties": EXT,
                      "properties": {"name": STR, "in": {"enum": ["query", "header", "path", "cookie"]},
                                     "description": STR, "required": {"type": "boolean"},
                                     "deprecated": {"type": "boolean"}, "allowEmptyValue": {"type": "boolean"},
                                     "style": STR, "explode": {"type": "boolean"}, "allowReserved": {"type": "boolean"},
                                     "schema": {"type": ["object", "boolean"]}, "example": {},
                                     "examples": {"type": "object"}, "content": {"type": "object"}},
                      "oneOf": [{"required": ["schema"]}, {"required": ["content"]}],
                      "if": {"properties": {"in": {"const": "path"}}},
                      "then": {"required": ["required"], "properties": {"required": {"const": True}}}},
        "header": {"type": "object", "additionalProperties": False, "patternProperties": EXT, "properties": {
            "description": STR, "required": {"type": "boolean"}, "deprecated": {"type": "boolean"},
            "style": STR, "explode": {"type": "boolean"}, "schema": {"type": ["object", "boolean"]},
            "example": {}, "examples": {"type": "object"}, "content": {"type": "object"}}},
        "requestBody": {"type": "object", "required": ["content"], "additionalProperties": False,
                        "patternProperties": EXT, "properties": {
                            "description": STR, "required": {"type": "boolean"},
                            "content": map_of({"$ref": "#/$defs/mediaType"})}},
        "securityScheme": {"type": "object", "required": ["type"], "additionalProperties": False,
                           "patternProperties": EXT, "properties": {
                               "type": {"enum": ["apiKey", "http", "mutualTLS", "oauth2", "openIdConnect"]},
                               "description": STR, "name": STR, "in": STR, "scheme": STR, "bearerFormat": STR,
                               "flows": {"type": "object"}, "openIdConnectUrl": STR},
                           "if": {"properties": {"type": {"const": "http"}}}, "then": {"required": ["scheme"]}},
    },
}

CONTRACT_OPERATIONS = {("/v1/health", "get"), ("/v1/schema", "get"), ("/v1/studies", "get"),
                       ("/v1/studies", "post"), ("/v1/studies/{id}", "get"), ("/v1/studies/{id}", "delete"),
                       ("/v1/studies/{id}/result", "get"), ("/v1/studies/{id}/summary", "get")}
METHODS = ("get", "put", "post", "delete", "options", "head", "patch", "trace")


def operations():
    for path, item in SPEC["paths"].items():
        for m in METHODS:
            if m in item:
                yield path, m, item, item[m]


def parameters_of(item, op):
    return [deref(p) for p in item.get("parameters", []) + op.get("parameters", [])]


def walk(node, where=""):
    """Every (pointer, dict) in the document."""
    if isinstance(node, dict):
        yield where, node
        for k, v in node.items():
            yield from walk(v, f"{where}/{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from walk(v, f"{where}/{i}")


class OpenApiDocument(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        if SPEC is None:
            raise AssertionError(SPEC_ERROR)

    def test_structure(self):
        errors = [f"/{'/'.join(map(str, e.absolute_path))}: {e.message[:300]}"
                  for e in jsonschema.Draft202012Validator(OPENAPI_31_STRUCTURE).iter_errors(SPEC)]
        self.assertEqual(errors, [], "not an OpenAPI 3.1 document")
        self.assertEqual(SPEC["info"]["version"], "0.1.0")
        self.assertEqual(SPEC.get("jsonSchemaDialect"), "https://json-schema.org/draft/2020-12/schema")

    def test_refs_resolve(self):
        for where, node in walk(SPEC):
            ref = node.get("$ref")
            if not isinstance(ref, str):
                continue
            with self.subTest(ref=ref, at=where):
                if ref.startswith("#/"):
                    deref({"$ref": ref})  # KeyError when dangling
                else:
                    target = (SPEC_PATH.parent / ref.split("#")[0])
                    self.assertTrue(target.is_file(), f"{where}: $ref {ref} names no file beside the spec")
                    self.assertEqual(target.resolve(), STUDY_SCHEMA_PATH.resolve())

    def test_schemas_are_json_schema_2020_12(self):
        for name, schema in SPEC["components"]["schemas"].items():
            with self.subTest(schema=name):
                jsonschema.Draft202012Validator.check_schema(schema)
        for where, node in walk(SPEC["paths"]):
            if "schema" in node and isinstance(node["schema"], dict):
                with self.subTest(at=where):
                    jsonschema.Draft202012Validator.check_schema(node["schema"])
                    spec_validator(node["schema"]).is_valid(None)  # every $ref in it resolves

    def test_operations_are_the_contract(self):
        self.assertEqual({(p, m) for p, m, _, _ in operations()}, CONTRACT_OPERATIONS)
        ids = [op.get("operationId") for _, _, _, op in operations()]
        self.assertEqual(len(set(ids)), len(ids), f"operationIds not unique: {ids}")
        for path, m, item, op in operations():
            with self.subTest(op=f"{m} {path}"):
                params = parameters_of(item, op)
                declared = {p["name"] for p in params if p["in"] == "path"}
                self.assertEqual(declared, set(re.findall(r"\{([^}]+)\}", path)), "path parameters")
                for p in params:
                    if p["in"] == "path":
                        self.assertEqual(deref(p["schema"])["pattern"], "^[0-9a-f]{24}$")
                    if p["in"] == "header":
                        self.assertNotIn(p["name"].lower(), ("accept", "content-type", "authorization"),
                                         "OpenAPI ignores this header parameter")
                for status in op["responses"]:
                    if status != "default":
                        self.assertIn(int(status), set(CODE_STATUS.values()) | {200, 202, 204, 206}, status)

    def test_security(self):
        schemes = SPEC["components"]["securitySchemes"]
        self.assertEqual(schemes["bearer"]["type"], "http")
        self.assertEqual(schemes["bearer"]["scheme"].lower(), "bearer")
        self.assertEqual(SPEC["security"], [{"bearer": []}])
        for path, m, _, op in operations():
            with self.subTest(op=f"{m} {path}"):
                if path == "/v1/health":
                    self.assertEqual(op.get("security"), [], "health needs no token")
                else:
                    self.assertNotIn("security", op, "the global bearer requirement applies")
                    self.assertIn("401", op["responses"])

    def test_error_codes(self):
        schemas = SPEC["components"]["schemas"]
        self.assertEqual(set(schemas["ErrorCode"]["enum"]), set(CODE_STATUS))
        self.assertTrue(all(isinstance(c, str) for c in schemas["ErrorCode"]["enum"]))
        err = {"$ref": "#/components/schemas/Error"}
        good = [{"code": "not_found", "message": "no such route"},
                {"code": "invalid_study", "message": "2 problems",
                 "problems": [{"pointer": "/base/cargo/mass_kg", "found": "\"heavy\"", "allowed": "a number"}]},
                {"code": "over_budget", "message": "too big",
                 "limits": {"cases": {"found": 4, "allowed": 2}, "particle_steps": {"found": 1e6, "allowed": 1e11},
                            "output_bytes": {"found": 1e6, "allowed": 2e9}}},
                # the case count over its limit: no case was read, so no other estimate
                {"code": "over_budget", "message": "x", "limits": {"cases": {"found": 4, "allowed": 2}}}]
        bad = [{"code": "oops", "message": "x"}, {"message": "no code"}, {"code": "invalid_study", "message": "x"},
               {"code": "over_budget", "message": "x"},
               {"code": "over_budget", "message": "x", "limits": {"particle_steps": {"found": 1e6, "allowed": 1e11}}},
               {"code": "over_budget", "message": "x", "limits": {"cases": {"found": 4, "allowed": -2}}}]
        for e in good:
            self.assertEqual(schema_errors(err, e), [], e)
        for e in bad:
            self.assertNotEqual(schema_errors(err, e), [], f"accepted {e}")

    def test_submit_operation(self):
        op = SPEC["paths"]["/v1/studies"]["post"]
        self.assertEqual(op["requestBody"]["content"]["application/json"]["schema"], {"$ref": "study.schema.json"})
        self.assertTrue(op["requestBody"]["required"])
        key = next(p for p in parameters_of(SPEC["paths"]["/v1/studies"], op) if p["name"] == "Idempotency-Key")
        self.assertEqual(key["in"], "header")
        rx = re.compile(key["schema"]["pattern"])
        for ok in ("a", "sha256-" + "0" * 64, "~" * 200, "A!b#c"):
            self.assertTrue(rx.match(ok), ok)
        for no in ("", "a b", "x" * 201, "clé", "tab\there"):
            self.assertFalse(rx.match(no), no)
        self.assertEqual(set(op["responses"]), {"202", "400", "401", "411", "413", "415", "422", "default"})
        accepted = deref(op["responses"]["202"])
        self.assertTrue(deref(accepted["headers"]["Location"])["required"])
        body = {"$ref": "study.schema.json"}
        self.assertEqual(schema_errors(body, json.loads(TINY.read_text())), [])
        self.assertNotEqual(schema_errors(body, {"name": "x", "colour": "red"}), [])

    def test_list_parameters(self):
        params = {p["name"]: p for p in parameters_of(SPEC["paths"]["/v1/studies"], SPEC["paths"]["/v1/studies"]["get"])}
        self.assertEqual(set(params), {"limit", "before"})
        limit = deref(params["limit"]["schema"])
        self.assertEqual((limit["type"], limit["minimum"], limit["maximum"], limit["default"]), ("integer", 1, 200, 50))
        self.assertEqual(deref(params["before"]["schema"])["pattern"], "^[0-9a-f]{24}$")

    def test_result_and_summary(self):
        result = SPEC["paths"]["/v1/studies/{id}/result"]["get"]["responses"]
        self.assertEqual(list(deref(result["200"])["content"]), ["application/x-hdf5"])
        self.assertIn("Content-Disposition", deref(result["200"])["headers"])
        for p in ("/v1/studies/{id}/result", "/v1/studies/{id}/summary"):
            self.assertIn("409", SPEC["paths"][p]["get"]["responses"])
            self.assertIn("404", SPEC["paths"][p]["get"]["responses"])
        delete = SPEC["paths"]["/v1/studies/{id}"]["delete"]["responses"]
        self.assertIn("202", delete)
        self.assertNotIn("content", deref(delete["204"]))

    def test_status_schema(self):
        st = {"id": "0123456789abcdef01234567", "name": "tiny", "state": "running",
              "submitted_utc": "2026-12-13T14:05:00Z", "started_utc": "2026-12-13T14:05:01Z", "finished_utc": None,
              "case_count": 1, "cases_finished": 0, "cases_failed": 0, "cases_refused": 0, "attempts": 1, "error": "",
              "wall_time_s": 0.5, "simulated_s": 0.1,
              "links": {"self": "/v1/studies/0123456789abcdef01234567",
                        "result": "/v1/studies/0123456789abcdef01234567/result",
                        "summary": "/v1/studies/0123456789abcdef01234567/summary"},
              "cases": [{"index": 0, "name": "base", "state": "running", "simulated_s": 0.1, "end_s": 15,
                         "wall_time_s": 0.5, "error": ""}]}
        status = {"$ref": "#/components/schemas/Status"}
        self.assertEqual(schema_errors(status, st), [])
        for change in ({"state": "exploded"}, {"id": "0123456789ABCDEF01234567"}, {"finished_utc": "yesterday"},
                       {"cases": [{"index": 0}]}):
            self.assertNotEqual(schema_errors(status, dict(st, **change)), [], f"accepted {change}")
        header = {k: v for k, v in st.items() if k != "cases"}
        lst = {"$ref": "#/components/schemas/StudyList"}
        self.assertEqual(schema_errors(lst, {"studies": [header], "next": None}), [])
        self.assertEqual(schema_errors(lst, {"studies": [header],
                                             "next": "/v1/studies?limit=1&before=0123456789abcdef01234567"}), [])
        self.assertNotEqual(schema_errors(lst, {"studies": [st], "next": None}), [], "list items carry no cases")
        self.assertNotEqual(schema_errors(lst, {"studies": []}), [], "next is required")


# ---------------------------------------------------------------------------------------------
# 2. A study's life: submit, follow, result, summary, list, DELETE, the client
# ---------------------------------------------------------------------------------------------
class Lifecycle(ServerTest):
    @classmethod
    def setUpClass(cls):
        cls.server = Server("lifecycle")
        cls.tiny_body = TINY.read_bytes()
        cls.submitted = cls.server.submit(cls.tiny_body, key="lifecycle-tiny")
        cls.tiny_id = cls.submitted.json_or_none().get("id") if cls.submitted.status == 202 else None
        cls.tiny_final = None

    def tiny(self):
        if self.tiny_id is None:
            self.fail(f"the tiny study was refused: {self.submitted!r}")
        if type(self).tiny_final is None:
            type(self).tiny_final = self.server.wait(self.tiny_id, timeout=90)
        return type(self).tiny_final

    def test_01_health_and_schema(self):
        r = self.server.get("/v1/health")
        self.assertEqual(r.status, 200, r)
        self.assertEqual(r.json(), {"status": "ok", "version": "0.1.0"})
        r = self.server.get("/v1/schema")
        self.assertEqual(r.status, 200, r)
        self.assertEqual((r.header("Content-Type") or "").split(";")[0], "application/schema+json")
        self.assertEqual(r.body.decode(), silodyn("schema").stdout, "not the bytes of `silodyn schema`")
        self.assertEqual(r.json(), STUDY_SCHEMA)
        self.assertEqual(Path(self.server.listed_data).resolve(), self.server.data.resolve(),
                         "the listening line names another data directory")

    def test_02_submit_answer(self):
        r = self.submitted
        self.assertEqual(r.status, 202, r)
        st = r.json()
        self.assertRegex(st["id"], ID_RE)
        self.assertEqual(r.header("Location"), f"/v1/studies/{st['id']}")
        self.assertIsNone(r.header("Idempotent-Replayed"), "a first submission is no replay")
        self.assertEqual(set(st), STATUS_KEYS | {"notes"})  # the answer to a submission has notes
        self.assertEqual(st["notes"], [])
        self.assertEqual(st["name"], "tiny")
        self.assertIn(st["state"], ("queued", "running"))
        self.assertEqual(st["case_count"], 4)
        self.assertEqual([c["name"] for c in st["cases"]], TINY_CASES)
        self.assertEqual([c["index"] for c in st["cases"]], [0, 1, 2, 3])
        for c in st["cases"]:
            self.assertEqual(set(c), CASE_KEYS)
            self.assertIn(c["state"], ("pending", "running", "ok", "failed"))
        self.assertEqual(st["links"], {"self": f"/v1/studies/{st['id']}", "result": f"/v1/studies/{st['id']}/result",
                                       "summary": f"/v1/studies/{st['id']}/summary"})
        self.assertRegex(st["submitted_utc"], UTC_RE)
        self.assertIsNone(st["finished_utc"])
        self.assertEqual(st["error"], "")

    def test_02b_settings_without_effect_are_noted(self):
        body = json.dumps({"name": "noted", "base": {"cargo": {"model": "none", "mass_kg": 3000},
                                                     "maneuver": {"type": "braking", "speed_m_s": 5}}}).encode()
        r = self.server.submit(body)
        self.assertEqual(r.status, 202, r)
        self.assertEqual([n["pointer"] for n in r.json()["notes"]], ["/base/cargo/mass_kg"])

    def test_03_idempotent_replay(self):
        r = self.server.submit(self.tiny_body, key="lifecycle-tiny")
        self.assertEqual(r.status, 202, r)
        self.assertEqual(r.json()["id"], self.tiny_id, "the same key and body: the same study")
        self.assertEqual((r.header("Idempotent-Replayed") or "").lower(), "true")
        self.assertEqual(r.header("Location"), f"/v1/studies/{self.tiny_id}")

    def test_04_status_after_the_run(self):
        st = self.tiny()
        self.assertEqual(st["state"], "failed", "a case failed: the study is failed")
        self.assertEqual([c["state"] for c in st["cases"]], ["ok", "ok", "ok", "failed"])
        self.assertIn("overlap", st["cases"][3]["error"])
        self.assertEqual([c["error"] for c in st["cases"][:3]], ["", "", ""])
        self.assertTrue(st["error"], "a failed study says why")
        self.assertEqual(st["cases_failed"], 1)
        self.assertEqual(st["cases_finished"], 4, "every case has finished (ok or failed)")
        self.assertEqual(st["attempts"], 1)
        for k in ("submitted_utc", "started_utc", "finished_utc"):
            self.assertRegex(st[k] or "", UTC_RE, k)
        self.assertLessEqual(st["submitted_utc"], st["started_utc"])
        self.assertLessEqual(st["started_utc"], st["finished_utc"])
        with h5py.File(cli_result(TINY), "r") as f:
            for c in st["cases"][:3]:
                self.assertAlmostEqual(c["simulated_s"], f["cases"][c["name"]].attrs["simulated_time_s"], delta=1e-6,
                                       msg=c["name"])
                self.assertGreater(c["end_s"], 0, c["name"])
                self.assertGreater(c["wall_time_s"], 0, c["name"])
        self.assertGreater(st["simulated_s"], 0)

    def test_05_result_equals_the_cli(self):
        self.tiny()
        r = self.server.get(f"/v1/studies/{self.tiny_id}/result")
        self.assertEqual(r.status, 200, r)
        self.assertEqual((r.header("Content-Type") or "").split(";")[0], "application/x-hdf5")
        self.assertEqual(r.header("Content-Disposition"), 'attachment; filename="tiny.h5"')
        out = TMP / "lifecycle_tiny.h5"
        out.write_bytes(r.body)
        diffs = compare_files(cli_result(TINY), out)
        if diffs:
            self.fail("the served file (B) differs from `silodyn run`'s (A) beyond the timing fields:\n  "
                      + "\n  ".join(diffs[:40]))
        # one byte range (resuming a download); several ranges: the whole file; past the end: 416
        whole, size = r.body, len(r.body)
        path = f"/v1/studies/{self.tiny_id}/result"
        for rng, first, last in (("bytes=0-9", 0, 9), (f"bytes={size - 5}-", size - 5, size - 1),
                                 ("bytes=-7", size - 7, size - 1), (f"bytes=100-{size + 50}", 100, size - 1)):
            with self.subTest(rng):
                p = self.server.get(path, headers={"Range": rng})
                self.assertEqual(p.status, 206, p)
                self.assertEqual(p.header("Content-Range"), f"bytes {first}-{last}/{size}")
                self.assertEqual(p.body, whole[first:last + 1])
        p = self.server.get(path, headers={"Range": "bytes=0-9,20-29"})
        self.assertEqual(p.status, 200, p)
        self.assertEqual(p.body, whole)
        for rng in (f"bytes={size}-", "bytes=999999999-", f"bytes={size + 10}-{size + 20}"):
            with self.subTest(rng):
                p = self.server.get(path, headers={"Range": rng})
                self.assertError(p, 416, "range_not_satisfiable", rng)
                self.assertEqual(p.header("Content-Range"), f"bytes */{size}")

    def test_06_summary_equals_inspect(self):
        self.tiny()
        r = self.server.get(f"/v1/studies/{self.tiny_id}/summary")
        self.assertEqual(r.status, 200, r)
        self.assertEqual(without_timing(r.json()), without_timing(cli_summary(TINY)))

    def test_07_list_newest_first_and_pages(self):
        self.tiny()
        ids = [self.server.submit_ok(light_study(n)) for n in ("list-a", "list-b", "list-c")]
        for sid in ids:
            self.server.wait(sid, timeout=30)
        r = self.server.get("/v1/studies")
        self.assertEqual(r.status, 200, r)
        j = r.json()
        listed = [s["id"] for s in j["studies"]]
        self.assertEqual(listed[:3], ids[::-1], "newest first")
        self.assertIn(self.tiny_id, listed)
        self.assertLess(listed.index(ids[0]), listed.index(self.tiny_id))
        self.assertEqual(len(set(listed)), len(listed))
        self.assertIsNone(j["next"], "everything fits the default page of 50")
        for s in j["studies"]:
            self.assertNotIn("cases", s)
            self.assertEqual(set(s), STATUS_KEYS - {"cases"})
        # limit=1 and the next links walk the same list.
        walked, link, pages = [], "/v1/studies?limit=1", 0
        while link:
            pages += 1
            self.assertLess(pages, 50, "next links do not end")
            r = self.server.get(link)
            self.assertEqual(r.status, 200, f"{link}: {r!r}")
            page = r.json()
            self.assertEqual(len(page["studies"]), 1, link)
            walked += [s["id"] for s in page["studies"]]
            link = page["next"]
            if link:
                self.assertEqual(link, f"/v1/studies?limit=1&before={walked[-1]}")
        self.assertEqual(walked, listed)
        r = self.server.get(f"/v1/studies?limit=2&before={ids[2]}")
        self.assertEqual([s["id"] for s in r.json()["studies"]], [ids[1], ids[0]])
        self.assertEqual(r.json()["next"], f"/v1/studies?limit=2&before={ids[0]}")
        r = self.server.get(f"/v1/studies?limit=200&before={listed[-1]}")
        self.assertEqual(r.json(), {"studies": [], "next": None}, "nothing before the oldest")
        # a page link whose study another client deleted still leads on
        r = self.server.get(f"/v1/studies?limit=1&before={ids[2]}")
        link = r.json()["next"]
        self.assertEqual(link, f"/v1/studies?limit=1&before={ids[1]}")
        self.assertEqual(self.server.request("DELETE", f"/v1/studies/{ids[1]}").status, 204)
        r = self.server.get(link)
        self.assertEqual(r.status, 200, r)
        self.assertEqual([s["id"] for s in r.json()["studies"]], [ids[0]])

    def test_07b_a_range_header_cuts_only_the_results_file(self):
        """httplib applied a Range header to every answer: a status's JSON, an error and a
        submission's answer came back cut to the range."""
        self.tiny()  # finished: its result can be asked for
        for path in (f"/v1/studies/{self.tiny_id}", "/v1/studies", "/v1/health", "/v1/studies/ffffffffffffffffffffffff"):
            r = self.server.get(path, headers={"Range": "bytes=0-20"})
            self.assertIn(r.status, (200, 404), r)
            self.assertIsNone(r.header("Content-Range"), f"{path}: {r!r}")
            self.assertIsInstance(r.json(), dict, f"{path}: the body is whole JSON")
        r = self.server.submit(light_study("range-submit"), headers={"Range": "bytes=0-10"})
        self.assertEqual(r.status, 202, r)
        self.assertIn("id", r.json())
        self.server.wait(r.json()["id"], timeout=30)
        r = self.server.get(f"/v1/studies/{self.tiny_id}/result", headers={"Range": "bytes=0-20"})
        self.assertEqual(r.status, 206, r)
        self.assertEqual(len(r.body), 21)

    def test_08_cancel_running_and_queued(self):
        self.tiny()
        a = self.server.submit_ok(renamed(QUICK, "cancel-running"))
        b = self.server.submit_ok(renamed(QUICK, "cancel-queued"))
        sb = self.server.status(b)
        self.assertEqual(sb["state"], "queued", "one worker: the second study waits")
        for what in ("result", "summary"):
            self.assertError(self.server.get(f"/v1/studies/{b}/{what}"), 409, "not_finished", what)
        r = self.server.request("DELETE", f"/v1/studies/{b}")
        self.assertEqual(r.status, 202, r)
        self.assertIn(r.json()["state"], ("queued", "cancelled"))
        sb = self.server.wait(b, timeout=10, what="cancelled")
        self.assertEqual(sb["state"], "cancelled")
        self.assertTrue(all(c["state"] in ("pending", "cancelled") for c in sb["cases"]), sb["cases"])
        self.assertIsNotNone(sb["finished_utc"])
        self.assertError(self.server.get(f"/v1/studies/{b}/result"), 404, "no_result", "cancelled before any case ran")
        self.assertError(self.server.get(f"/v1/studies/{b}/summary"), 404, "no_result", "summary")

        self.server.wait(a, lambda st: st["state"] != "queued", timeout=30, what="started")
        r = self.server.request("DELETE", f"/v1/studies/{a}")
        self.assertEqual(r.status, 202, r)
        self.assertIn(r.json()["state"], ("running", "cancelled"))
        sa = self.server.wait(a, timeout=20)
        self.assertEqual(sa["state"], "cancelled", "cancelled while running")
        self.assertTrue(all(c["state"] in ("ok", "cancelled") for c in sa["cases"]), sa["cases"])
        self.assertIn("cancelled", [c["state"] for c in sa["cases"]])
        r = self.server.get(f"/v1/studies/{a}/result")
        if r.status == 200:  # the finished cases were written, the others marked cancelled
            out = TMP / "cancelled.h5"
            out.write_bytes(r.body)
            with h5py.File(out, "r") as f:
                self.assertEqual(int(f.attrs["case_count"]), 4)
                for name, g in f["cases"].items():
                    self.assertIn(g.attrs["status"].decode() if isinstance(g.attrs["status"], bytes)
                                  else g.attrs["status"], ("ok", "cancelled"), name)
        else:
            self.assertError(r, 404, "no_result", "a cancelled study without a file")

        # Finished (cancelled) studies: DELETE deletes.
        for sid in (b, a):
            r = self.server.request("DELETE", f"/v1/studies/{sid}")
            self.assertEqual(r.status, 204, r)
            self.assertEqual(r.body, b"")
            self.assertError(self.server.get(f"/v1/studies/{sid}"), 404, "study_not_found", "after DELETE")
            self.assertError(self.server.get(f"/v1/studies/{sid}/result"), 404, "study_not_found", "after DELETE")
            self.assertError(self.server.request("DELETE", f"/v1/studies/{sid}"), 404, "study_not_found", "twice")
            self.assertFalse((self.server.data / "studies" / sid).exists(), "a deleted study's files are left")
            self.assertNotIn(sid, [s["id"] for s in self.server.get("/v1/studies?limit=200").json()["studies"]])

    def test_08b_a_settling_case_says_so(self):
        """While a granular case settles its bed, its status says `stage: settle` with the settling
        time so far (its maneuver time still 0); a bed told to settle for at least 60 s takes long
        enough to be seen, then the study is cancelled."""
        self.tiny()
        body = {"name": "settle-stage", "base": {
            "tank": {"preset": "box-2"},
            "cargo": {"model": "granular", "particles": 150, "material": {"radius_m": 0.1}},
            "maneuver": {"type": "braking", "speed_m_s": 5},
            "solver": {"settle": {"min_time_s": 60, "max_time_s": 600}}}}
        sid = self.server.submit_ok(json.dumps(body).encode())

        def settling(st):
            return any(c.get("stage") == "settle" and c.get("settled_s", 0) > 0 for c in st.get("cases", []))
        st = self.server.wait(sid, settling, timeout=30, what="settling")
        case = st["cases"][0]
        self.assertEqual(case["state"], "running", case)
        self.assertEqual(case["simulated_s"], 0.0, case)
        self.assertLessEqual(case["settled_s"], 600.0, case)
        r = self.server.request("DELETE", f"/v1/studies/{sid}")
        self.assertEqual(r.status, 202, r)
        st = self.server.wait(sid, timeout=20, what="cancelled")
        self.assertEqual(st["state"], "cancelled", st)
        self.assertNotIn("stage", st["cases"][0], "a case that no longer runs has no stage")

    def test_09_delete_done(self):
        sid = self.server.submit_ok(light_study("delete-done"))
        st = self.server.wait(sid, timeout=30)
        self.assertEqual(st["state"], "done", st)
        self.assertEqual(self.server.get(f"/v1/studies/{sid}/result").status, 200)
        r = self.server.request("DELETE", f"/v1/studies/{sid}")
        self.assertEqual(r.status, 204, r)
        self.assertError(self.server.get(f"/v1/studies/{sid}"), 404, "study_not_found", "after DELETE")
        self.assertError(self.server.get(f"/v1/studies/{sid}/summary"), 404, "study_not_found", "after DELETE")

    def test_10_client_script(self):
        self.tiny()
        out = TMP / "client" / "tiny.h5"
        cmd = ["/usr/bin/python3", str(CLIENT), str(TINY), "-o", str(out), "--url", self.server.url,
               "--poll-s", "0.1", "--timeout-s", "120"]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=150, env=ENV, cwd=TMP)
        self.assertEqual(r.returncode, 1, "a case fails: exit 1 (as silodyn run)\n" + describe(r))
        self.assertTrue(out.is_file(), describe(r))
        self.assertEqual([p.name for p in out.parent.iterdir()], ["tiny.h5"], "temporary files left")
        diffs = compare_files(cli_result(TINY), out)
        self.assertEqual(diffs, [], "the client's file differs from `silodyn run`'s")
        for name in TINY_CASES:
            self.assertTrue(any(line.split()[:1] == [name] for line in r.stdout.splitlines()), r.stdout)
        self.assertIn("stopping_distance", r.stdout)
        self.assertIn(f"results: {out}", r.stdout)
        m = re.search(r"submitted ([0-9a-f]{24})", r.stderr)
        self.assertIsNotNone(m, r.stderr)
        self.assertNotEqual(m.group(1), self.tiny_id, "the client's key is its own")
        # Again: the same file is the same study (Idempotency-Key from the content).
        r2 = subprocess.run(cmd, capture_output=True, text=True, timeout=150, env=ENV, cwd=TMP)
        self.assertEqual(r2.returncode, 1, describe(r2))
        self.assertIn(f"following the study submitted before {m.group(1)}", r2.stderr)
        self.assertEqual(compare_files(cli_result(TINY), out), [])
        self.assertEqual(out.stat().st_mode & 0o777, 0o666 & ~current_umask(), "the saved file's mode")
        # bad arguments: exit 2 at once, before anything is submitted (a traceback, a 7 s retry,
        # or a finished study whose file could not be saved, before)
        for what, extra in (("--poll-s nan", ["--poll-s", "nan"]), ("--poll-s inf", ["--poll-s", "inf"]),
                            ("--timeout-s -5", ["--timeout-s", "-5"]), ("no scheme", ["--url", "localhost:1"]),
                            ("-o a directory", ["-o", str(TMP)])):
            with self.subTest(what):
                args = ["/usr/bin/python3", str(CLIENT), str(TINY), "-o", str(TMP / "client" / "bad.h5"),
                        "--url", self.server.url, *extra]
                t0 = time.monotonic()
                r = subprocess.run(args, capture_output=True, text=True, timeout=60, env=ENV, cwd=TMP)
                self.assertEqual(r.returncode, 2, describe(r))
                self.assertNotIn("Traceback", r.stderr)
                self.assertLess(time.monotonic() - t0, 5)

    def test_11_client_refused_study(self):
        bad = TMP / "client_bad.json"
        bad.write_text(json.dumps({"name": "bad", "base": {"cargo": {"mass_kg": "heavy"}}}))
        out = TMP / "client_bad.h5"
        r = subprocess.run(["/usr/bin/python3", str(CLIENT), str(bad), "-o", str(out), "--url", self.server.url],
                           capture_output=True, text=True, timeout=60, env=ENV, cwd=TMP)
        self.assertEqual(r.returncode, 2, describe(r))
        self.assertIn("invalid_study", r.stderr)
        self.assertIn("/base/cargo/mass_kg", r.stderr)
        self.assertFalse(out.exists())

    def test_12_client_module(self):
        sys.path.insert(0, str(CLIENT.parent))
        try:
            import client
        finally:
            sys.path.remove(str(CLIENT.parent))
        body = light_study("client-module")
        st = client.submit(body, url=self.server.url)
        self.assertRegex(st["id"], ID_RE)
        self.assertFalse(st["replayed"])
        self.assertTrue(client.submit(body, url=self.server.url)["replayed"])
        seen = []
        final = client.wait(st["id"], url=self.server.url, poll_s=0.05, timeout_s=30, on_progress=seen.append)
        self.assertEqual(final["state"], "done")
        self.assertEqual(client.status(st["id"], url=self.server.url)["state"], "done")
        out = client.download(st["id"], TMP / "client_module" / "x.h5", url=self.server.url)
        with h5py.File(out, "r") as f:
            self.assertEqual(f.attrs["study_name"], "client-module")
        self.assertEqual(client.summary(st["id"], url=self.server.url)["study"], "client-module")
        with self.assertRaises(client.ApiError) as e:
            client.status(NO_SUCH_ID, url=self.server.url)
        self.assertEqual((e.exception.status, e.exception.code), (404, "study_not_found"))
        with self.assertRaises(client.ApiError) as e:
            client.submit(b'{"name": "x", "colour": 1}', url=self.server.url)
        self.assertEqual(e.exception.code, "invalid_study")
        self.assertIn("/colour", [p["pointer"] for p in e.exception.problems])

    def test_14_recorded_invalid_cases(self):
        # "invalid_cases": "record": the study is accepted, its refused cases are `refused` from
        # the submission on (with their problems), the others run, the file is `silodyn run`'s.
        study = dict(LIGHT, name="record-invalid", invalid_cases="record")
        study["sweep"] = {"cases": [
            {"name": "fine"},
            {"name": "torque-above", "set": {"/maneuver/brake_torque_Nm": {"front": 2e6, "rear": 5000}}},
            {"name": "too-stiff", "set": {"/cargo/model": "granular", "/cargo/particles": 10,
                                           "/cargo/material/k_n_N_m": 1e9}}]}
        path = TMP / "record_invalid.json"
        path.write_text(json.dumps(study))
        r = self.server.submit(path.read_bytes())
        self.assertEqual(r.status, 202, r)
        st = r.json()
        self.assertEqual([c["state"] for c in st["cases"]][1:], ["refused", "refused"], st["cases"])
        self.assertIn("/sweep/cases/1/set/~1maneuver~1brake_torque_Nm/front", st["cases"][1]["error"])
        self.assertIn("1e+06", st["cases"][1]["error"])
        self.assertIn("stability limit", st["cases"][2]["error"])
        self.assertIn('"auto"', st["cases"][2]["error"])
        st = self.server.wait(st["id"], timeout=30)
        self.assertEqual(st["state"], "failed", "a refused case: the study is not done (as silodyn run's exit 1)")
        self.assertEqual([c["state"] for c in st["cases"]], ["ok", "refused", "refused"])
        self.assertEqual((st["cases_finished"], st["cases_failed"], st["cases_refused"]), (3, 0, 2))
        self.assertIn("2 of 3 cases refused: torque-above too-stiff", st["error"])
        r = self.server.get(f"/v1/studies/{st['id']}/result")
        self.assertEqual(r.status, 200, r)
        out = TMP / "record_invalid_served.h5"
        out.write_bytes(r.body)
        self.assertEqual(compare_files(cli_result(path), out), [])
        with h5py.File(out, "r") as f:
            self.assertEqual(text(f["cases/too-stiff"].attrs["status"]), "refused")
            self.assertIn("stability limit", text(f["cases/too-stiff"].attrs["error"]))
        summary = self.server.get(f"/v1/studies/{st['id']}/summary").json()
        self.assertEqual([c["status"] for c in summary["cases"]], ["ok", "refused", "refused"])

    def test_13_data_dir(self):
        self.tiny()
        d = self.server.data
        self.assertTrue((d / "silodyn.db").is_file(), "no DIR/silodyn.db")
        self.assertTrue((d / "studies" / self.tiny_id / "result.h5").is_file(), "no DIR/studies/<id>/result.h5")
        self.assertTrue((d / "beds").is_dir() and any((d / "beds").iterdir()), "the bed cache is not DIR/beds")
        self.assertFalse((TMP / "env_cache").exists(), "the server wrote into SILODYN_CACHE_DIR, not DIR/beds")


# ---------------------------------------------------------------------------------------------
# 3. What the server refuses
# ---------------------------------------------------------------------------------------------
JSON_CT = {"Content-Type": "application/json"}


def study(**kw):
    return json.dumps(kw).encode()


# (what, method, path, headers, body, [(status, code), ...] allowed, problem pointer or None)
CORPUS = [
    ("truncated JSON", "POST", "/v1/studies", JSON_CT, b'{"name": "x",', [(400, "malformed_json")], None),
    ("not JSON", "POST", "/v1/studies", JSON_CT, b"name=x", [(400, "malformed_json")], None),
    ("empty body", "POST", "/v1/studies", JSON_CT, b"", [(400, "malformed_json")], None),
    ("trailing garbage", "POST", "/v1/studies", JSON_CT, b'{"name": "x"} x', [(400, "malformed_json")], None),
    ("invalid UTF-8", "POST", "/v1/studies", JSON_CT, b'{"name": "\xff\xfe"}', [(400, "malformed_json")], None),
    ("JSON array", "POST", "/v1/studies", JSON_CT, b"[]", [(400, "invalid_study")], ""),  # "": the whole document
    ("a convergence plan", "POST", "/v1/studies", JSON_CT,
     json.dumps({"name": "plan", "ladders": [{"name": "dt", "path": "/solver/dem_dt_s", "values": [1e-4]}]}).encode(),
     [(400, "invalid_study")], "/ladders"),
    ("JSON string", "POST", "/v1/studies", JSON_CT, b'"tiny"', [(400, "invalid_study")], None),
    ("no name", "POST", "/v1/studies", JSON_CT, b"{}", [(400, "invalid_study")], None),
    ("name of the wrong type", "POST", "/v1/studies", JSON_CT, study(name=5), [(400, "invalid_study")], "/name"),
    ("name with a slash", "POST", "/v1/studies", JSON_CT, study(name="../x"), [(400, "invalid_study")], "/name"),
    ("number as a string", "POST", "/v1/studies", JSON_CT,
     study(name="x", base={"cargo": {"mass_kg": "heavy"}}), [(400, "invalid_study")], "/base/cargo/mass_kg"),
    ("out of range", "POST", "/v1/studies", JSON_CT,
     study(name="x", base={"maneuver": {"type": "braking", "speed_m_s": 1000}}), [(400, "invalid_study")],
     "/base/maneuver/speed_m_s"),
    ("unknown key", "POST", "/v1/studies", JSON_CT, study(name="x", colour="red"), [(400, "invalid_study")], "/colour"),
    ("unknown nested key", "POST", "/v1/studies", JSON_CT,
     study(name="x", base={"tank": {"preset": "box-2", "colour": 1}}), [(400, "invalid_study")], "/base/tank/colour"),
    ("vehicle file path", "POST", "/v1/studies", JSON_CT,
     study(name="v", base={"vehicle": "vehicles/paper_truck.json"}), [(400, "invalid_study")], "/base/vehicle"),
    ("vehicle absolute path", "POST", "/v1/studies", JSON_CT,
     study(name="v", base={"vehicle": "/etc/passwd"}), [(400, "invalid_study")], "/base/vehicle"),
    ("vehicle parent path", "POST", "/v1/studies", JSON_CT,
     study(name="v", base={"vehicle": "../../studies/vehicles/paper_truck"}), [(400, "invalid_study")], "/base/vehicle"),
    ("STL mesh file", "POST", "/v1/studies", JSON_CT,
     study(name="m", base={"tank": {"shape": "mesh", "stl_file": "/etc/passwd"}}), [(400, "invalid_study")],
     "/base/tank/stl_file"),
    ("vehicle path in a sweep", "POST", "/v1/studies", JSON_CT,
     study(name="s", sweep={"cases": [{"name": "a", "set": {"/vehicle": "/etc/passwd"}}]}),
     [(400, "invalid_study")], "/sweep"),
    ("over --max-body-bytes", "POST", "/v1/studies", JSON_CT,
     study(name="big", description="x" * 5000), [(413, "payload_too_large")], None),
    ("over --max-cases", "POST", "/v1/studies", JSON_CT, None, [(422, "over_budget")], None),  # body: tiny
    # counted before any case is read even when the sweep has a problem (a 10,000-case sweep with
    # one unnamed case took 3 s and 354 MB before its 400)
    ("over --max-cases, a sweep with a problem", "POST", "/v1/studies", JSON_CT,
     study(name="many-bad", base={"cargo": {"model": "none"}},
           sweep={"cases": [{"name": "a"}, {"set": {}}, {"name": "c"}]}), [(422, "over_budget")], None),
    ("over --max-particle-steps", "POST", "/v1/studies", JSON_CT,
     study(name="huge", base={"cargo": {"particles": 20000000, "material": {"radius_m": 0.001}},
                              "maneuver": {"type": "braking", "max_time_s": 3600},
                              "solver": {"dem_dt_s": "auto"}}), [(422, "over_budget")], None),
    # a rigid case from the settled bed settles one (it counted 0), and the settle runs up to
    # its max_time_s (it was not counted): both about 1.2e11 particle-steps, over 1e11
    ("over --max-particle-steps, rigid from the settled bed", "POST", "/v1/studies", JSON_CT,
     study(name="rigid-big", base={"cargo": {"model": "rigid", "particles": 20000, "material": {"radius_m": 0.02}},
                                   "solver": {"dem_dt_s": "auto", "settle": {"max_time_s": 600}}}),
     [(422, "over_budget")], None),
    ("over --max-particle-steps, the settle", "POST", "/v1/studies", JSON_CT,
     study(name="settle-big", base={"cargo": {"particles": 20000, "material": {"radius_m": 0.02}},
                                    "maneuver": {"type": "braking", "max_time_s": 1},
                                    "solver": {"dem_dt_s": "auto", "settle": {"max_time_s": 600}}}),
     [(422, "over_budget")], None),
    # a truck-only study whose series alone (a row every 1e-5 s for an hour, about 180 GB) ran a
    # server out of memory, and again at every restart
    ("over --max-output-bytes", "POST", "/v1/studies", JSON_CT,
     study(name="series-big", base={"cargo": {"model": "rigid", "rigid_mass_properties": "uniform_fill"},
                                    "maneuver": {"type": "braking", "max_time_s": 3600,
                                                 "brake_torque_Nm": {"front": 0, "rear": 0}},
                                    "solver": {"truck_dt_s": 1e-5}, "outputs": {"interval_s": 1e-5}}),
     [(422, "over_budget")], None),
    ("over --max-output-bytes, snapshots", "POST", "/v1/studies", JSON_CT,
     study(name="snapshots-big", base={"cargo": {"particles": 477},
                                       "maneuver": {"type": "braking", "max_time_s": 600},
                                       "outputs": {"snapshots_interval_s": 1e-4}}),
     [(422, "over_budget")], None),
    # JSON that crashed the server (1e5 levels: SIGSEGV printing it) or was read ambiguously
    ("nested 1000 deep", "POST", "/v1/studies", JSON_CT,
     b'{"name": "x", "description": ' + b"[" * 1000 + b"]" * 1000 + b"}", [(400, "malformed_json")], None),
    ("a key twice", "POST", "/v1/studies", JSON_CT, b'{"name": "a", "name": "b"}', [(400, "malformed_json")], None),
    ("a number beyond a double", "POST", "/v1/studies", JSON_CT,
     b'{"name": "x", "base": {"maneuver": {"speed_m_s": 1e400}}}', [(400, "malformed_json")], None),
    ("Content-Length not a number", "POST", "/v1/studies", dict(JSON_CT, **{"Content-Length": "abc"}), b"{}",
     [(400, "bad_request")], None),
    ("POST on health without a body", "POST", "/v1/health", {}, None, [(405, "method_not_allowed")], None),
    ("text/plain", "POST", "/v1/studies", {"Content-Type": "text/plain"}, light_study("ct"),
     [(415, "unsupported_media_type")], None),
    ("form", "POST", "/v1/studies", {"Content-Type": "application/x-www-form-urlencoded"}, b"name=x",
     [(415, "unsupported_media_type")], None),
    ("multipart", "POST", "/v1/studies", {"Content-Type": "multipart/form-data; boundary=x"}, b"--x--",
     [(415, "unsupported_media_type")], None),
    ("application/json with charset is JSON", "POST", "/v1/studies",
     {"Content-Type": "application/json; charset=utf-8"}, study(name="x", colour=1), [(400, "invalid_study")], "/colour"),
    ("no Content-Type is JSON", "POST", "/v1/studies", {}, study(name="x", colour=1), [(400, "invalid_study")], "/colour"),
    ("Idempotency-Key too long", "POST", "/v1/studies", dict(JSON_CT, **{"Idempotency-Key": "k" * 201}),
     light_study("key"), [(400, "bad_idempotency_key")], None),
    ("Idempotency-Key with a space", "POST", "/v1/studies", dict(JSON_CT, **{"Idempotency-Key": "a b"}),
     light_study("key"), [(400, "bad_idempotency_key")], None),
    ("Idempotency-Key not ASCII", "POST", "/v1/studies", dict(JSON_CT, **{"Idempotency-Key": "cl\xe9"}),
     light_study("key"), [(400, "bad_idempotency_key")], None),
    # An empty Idempotency-Key header is dropped by the HTTP parser: the same as no key.
    ("unknown route", "GET", "/v1/nothing", {}, None, [(404, "not_found")], None),
    ("root", "GET", "/", {}, None, [(404, "not_found")], None),
    ("other version", "GET", "/v2/studies", {}, None, [(404, "not_found")], None),
    ("unknown sub-resource", "GET", f"/v1/studies/{NO_SUCH_ID}/files", {}, None, [(404, "not_found")], None),
    ("extra segment", "GET", f"/v1/studies/{NO_SUCH_ID}/result/x", {}, None, [(404, "not_found")], None),
    ("PUT on the list", "PUT", "/v1/studies", JSON_CT, b"{}", [(405, "method_not_allowed")], None),
    ("DELETE on health", "DELETE", "/v1/health", {}, None, [(405, "method_not_allowed")], None),
    ("POST on schema", "POST", "/v1/schema", JSON_CT, b"{}", [(405, "method_not_allowed")], None),
    ("POST on a study", "POST", f"/v1/studies/{NO_SUCH_ID}", JSON_CT, b"{}", [(405, "method_not_allowed")], None),
    ("PUT on a result", "PUT", f"/v1/studies/{NO_SUCH_ID}/result", JSON_CT, b"{}", [(405, "method_not_allowed")], None),
    ("DELETE on a summary", "DELETE", f"/v1/studies/{NO_SUCH_ID}/summary", {}, None, [(405, "method_not_allowed")], None),
    ("PATCH on a study", "PATCH", f"/v1/studies/{NO_SUCH_ID}", JSON_CT, b"{}", [(405, "method_not_allowed")], None),
    ("short id", "GET", "/v1/studies/abc", {}, None, [(400, "bad_id")], None),
    ("upper-case id", "GET", "/v1/studies/0123456789ABCDEF01234567", {}, None, [(400, "bad_id")], None),
    ("23 characters", "GET", "/v1/studies/0123456789abcdef0123456", {}, None, [(400, "bad_id")], None),
    ("25 characters", "GET", "/v1/studies/0123456789abcdef012345678", {}, None, [(400, "bad_id")], None),
    ("not hex", "GET", "/v1/studies/0123456789abcdef0123456g", {}, None, [(400, "bad_id")], None),
    ("bad id, result", "GET", "/v1/studies/xyz/result", {}, None, [(400, "bad_id")], None),
    ("bad id, summary", "GET", "/v1/studies/xyz/summary", {}, None, [(400, "bad_id")], None),
    ("bad id, DELETE", "DELETE", "/v1/studies/xyz", {}, None, [(400, "bad_id")], None),
    ("percent-encoded dots", "GET", "/v1/studies/%2e%2e", {}, None, [(400, "bad_id")], None),
    ("NUL", "GET", "/v1/studies/%00", {}, None, [(400, "bad_id")], None),
    # One raw segment that decodes to a path: refused either as a bad id or as an unknown route.
    ("encoded path in the id", "GET", "/v1/studies/..%2F..%2Fetc%2Fpasswd", {}, None,
     [(400, "bad_id"), (404, "not_found")], None),
    ("encoded path, result", "GET", "/v1/studies/..%2F..%2Fetc%2Fpasswd/result", {}, None,
     [(400, "bad_id"), (404, "not_found")], None),
    ("dot segments", "GET", "/v1/studies/../../x", {}, None, [(404, "not_found")], None),
    ("dot segments to the data", "GET", "/v1/studies/../../silodyn.db", {}, None, [(404, "not_found")], None),
    ("no such study", "GET", f"/v1/studies/{NO_SUCH_ID}", {}, None, [(404, "study_not_found")], None),
    ("no such study, result", "GET", f"/v1/studies/{NO_SUCH_ID}/result", {}, None, [(404, "study_not_found")], None),
    ("no such study, summary", "GET", f"/v1/studies/{NO_SUCH_ID}/summary", {}, None, [(404, "study_not_found")], None),
    ("no such study, DELETE", "DELETE", f"/v1/studies/{NO_SUCH_ID}", {}, None, [(404, "study_not_found")], None),
    ("limit 0", "GET", "/v1/studies?limit=0", {}, None, [(400, "bad_query")], None),
    ("limit 201", "GET", "/v1/studies?limit=201", {}, None, [(400, "bad_query")], None),
    ("limit -1", "GET", "/v1/studies?limit=-1", {}, None, [(400, "bad_query")], None),
    ("limit abc", "GET", "/v1/studies?limit=abc", {}, None, [(400, "bad_query")], None),
    ("limit 1.5", "GET", "/v1/studies?limit=1.5", {}, None, [(400, "bad_query")], None),
    ("limit +5", "GET", "/v1/studies?limit=+5", {}, None, [(400, "bad_query")], None),
    ("limit twice", "GET", "/v1/studies?limit=5&limit=abc", {}, None, [(400, "bad_query")], None),
    ("before not an id", "GET", "/v1/studies?before=xyz", {}, None, [(400, "bad_query")], None),
]


class BadInputs(ServerTest):
    @classmethod
    def setUpClass(cls):
        cls.server = Server("bad_inputs", "--max-body-bytes", 4096, "--max-cases", 2)

    def test_1_corpus(self):
        self.assertLess(len(TINY.read_bytes()), 4096)
        for what, method, path, headers, body, allowed, pointer in CORPUS:
            if what == "over --max-cases":
                body = TINY.read_bytes()
            with self.subTest(what, request=f"{method} {path}"):
                r = self.server.request(method, path, body=body, headers=headers)
                j = r.json_or_none() or {}
                self.assertIn((r.status, j.get("code")), allowed, f"{what}: {r!r}")
                self.assertEqual((r.header("Content-Type") or "").split(";")[0], "application/json", what)
                self.assertTrue(j.get("message"), f"{what}: no message")
                if j.get("code") == "invalid_study":
                    pointers = [p.get("pointer") for p in j.get("problems", [])]
                    self.assertTrue(pointers, f"{what}: no problems")
                    if pointer == "":  # the whole document (RFC 6901), not "/" (the key "")
                        self.assertIn("", pointers, f"{what}: problems at {pointers}")
                    elif pointer:
                        self.assertTrue(any(p == pointer or p.startswith(pointer + "/") or
                                            (pointer == "/sweep" and p.startswith("/sweep")) for p in pointers),
                                        f"{what}: problems at {pointers}, expected {pointer}")
                if "/etc/passwd" in (body or b"").decode("latin-1") or "vehicle" in what:
                    for leak in (b"root:", b"parse error", b"cannot open", b"truncated", b"triangle"):
                        self.assertNotIn(leak, r.body, f"{what}: the server read the file it names: {r!r}")
                if r.status == 405:
                    allow = {m.strip().upper() for m in (r.header("Allow") or "").split(",")}
                    expected = {"/v1/health": {"GET"}, "/v1/schema": {"GET"}, "/v1/studies": {"GET", "POST"},
                                "/v1/studies/{id}": {"GET", "DELETE"}, "/v1/studies/{id}/result": {"GET"},
                                "/v1/studies/{id}/summary": {"GET"}}[route_of(path)]
                    self.assertTrue(expected <= allow, f"{what}: Allow {r.header('Allow')!r}, expected {expected}")
                if j.get("code") == "over_budget":
                    lim = j.get("limits", {})
                    if what.startswith("over --max-cases"):
                        self.assertEqual(lim.get("cases"), {"found": 4 if what == "over --max-cases" else 3, "allowed": 2}, r)
                        # counted before any case is read: no estimate of the cases' work
                        self.assertNotIn("particle_steps", lim, r)
                    elif what.startswith("over --max-output-bytes"):
                        self.assertGreater(lim["output_bytes"]["found"], lim["output_bytes"]["allowed"], r)
                        self.assertEqual(lim["output_bytes"]["allowed"], 2e9, r)
                        self.assertLessEqual(lim["particle_steps"]["found"], lim["particle_steps"]["allowed"], r)
                    else:
                        self.assertGreater(lim["particle_steps"]["found"], lim["particle_steps"]["allowed"], r)
                self.assertNotIn(b"root:", r.body, f"{what}: file contents in an answer")
        self.assertEqual(self.server.get("/v1/health").status, 200, "the server stopped answering")
        self.assertIsNone(self.server.p.poll(), "the server exited")
        listed = self.server.get("/v1/studies?limit=200").json()["studies"]
        self.assertEqual([s["name"] for s in listed], [], "a refused request made a study")

    def test_2_declared_huge_body(self):
        # 413 right after the headers, without reading 100 MB that never come.
        r, err, took = self.server.raw_partial_post("/v1/studies", JSON_CT, 100_000_000, 1000, timeout=20)
        self.assertIsNotNone(r, f"no answer ({err}) after {took:.1f} s")
        self.assertError(r, 413, "payload_too_large", "declared 100 MB")
        self.assertLess(took, 5, f"413 after {took:.1f} s: the server waited for the body it refuses")
        self.assertEqual(self.server.get("/v1/health").status, 200)

    def test_3_idempotency(self):
        body = light_study("idem")
        r1 = self.server.submit(body, key="idem-key-1")
        self.assertEqual(r1.status, 202, r1)
        sid = r1.json()["id"]
        r2 = self.server.submit(body, key="idem-key-1")
        self.assertEqual(r2.status, 202, r2)
        self.assertEqual(r2.json()["id"], sid)
        self.assertEqual((r2.header("Idempotent-Replayed") or "").lower(), "true")
        r3 = self.server.submit(light_study("idem-other"), key="idem-key-1")
        self.assertError(r3, 422, "idempotency_key_reused", "same key, another body")
        r4 = self.server.submit(body, key="idem-key-2")
        self.assertEqual(r4.status, 202, r4)
        self.assertNotEqual(r4.json()["id"], sid, "another key: another study")
        r5 = self.server.submit(body)
        self.assertEqual(r5.status, 202, r5)
        self.assertNotIn(r5.json()["id"], (sid, r4.json()["id"]), "no key: a new study every time")
        self.assertIsNone(r5.header("Idempotent-Replayed"))
        self.server.wait(sid, timeout=30)
        r6 = self.server.submit(body, key="idem-key-1")  # finished since: still the same study
        self.assertEqual((r6.status, r6.json()["id"]), (202, sid))

    def test_4_still_healthy(self):
        r = self.server.get("/v1/health")
        self.assertEqual(r.status, 200, r)
        self.assertIsNone(self.server.p.poll())


# ---------------------------------------------------------------------------------------------
# 4. The bearer token, and binds that need one
# ---------------------------------------------------------------------------------------------
class Token(ServerTest):
    TOKEN = "s3cr3t-t0ken-0123456789abcdef"

    @classmethod
    def setUpClass(cls):
        cls.token_file = TMP / "token"
        cls.token_file.write_text(f"  {cls.TOKEN}\n\n")
        cls.token_file.chmod(0o600)
        cls.server = Server("token", "--token-file", cls.token_file, token=cls.TOKEN)

    def test_health_needs_no_token(self):
        r = self.server.get("/v1/health", token=None)
        self.assertEqual(r.status, 200, r)

    def test_health_with_other_methods_and_the_scheme_in_any_case(self):
        self.assertError(self.server.request("POST", "/v1/health", token=None), 405, "method_not_allowed", "POST")
        for scheme in ("bearer", "BEARER", "BeArEr"):  # RFC 7235: the scheme's name is case-insensitive
            with self.subTest(scheme):
                r = self.server.get("/v1/studies", headers={"Authorization": f"{scheme} {self.TOKEN}"})
                self.assertEqual(r.status, 200, r)
        self.assertError(self.server.get("/v1/studies", headers={"Authorization": f"Bearer {self.TOKEN.upper()}"}),
                         401, "unauthorized", "the token itself is case-sensitive")

    def test_one_server_per_port_and_per_data_directory(self):
        # httplib's SO_REUSEPORT let a second server (here without a token) take half the
        # connections of the first; and two servers on one directory run a study twice
        for what, data, bind, message in (
                ("same port", TMP / "data_second", f"127.0.0.1:{self.server.port}", "cannot bind"),
                ("same data", self.server.data, "127.0.0.1:0", "another silodyn serve")):
            with self.subTest(what):
                p = subprocess.run([str(BIN), "serve", "--data", str(data), "--bind", bind], capture_output=True,
                                   text=True, timeout=15, env=ENV, cwd=TMP, stdin=subprocess.DEVNULL)
                self.assertEqual(p.returncode, 2, f"{what}: {p.stdout[:300]} {p.stderr[-800:]}")
                self.assertIn(message, p.stderr)
                self.assertNotIn("listening", p.stdout)
        self.assertEqual(self.server.get("/v1/health", token=None).status, 200)
        for _ in range(8):  # every connection still reaches the one server, which wants the token
            self.assertEqual(self.server.get("/v1/studies", token=None).status, 401)

    def test_missing_and_wrong_tokens(self):
        for what, headers in (("no token", {}), ("wrong token", {"Authorization": "Bearer wrong-token-0123456789"}),
                              ("token with a suffix", {"Authorization": f"Bearer {self.TOKEN}x"}),
                              ("token prefix", {"Authorization": f"Bearer {self.TOKEN[:-1]}"}),
                              ("basic", {"Authorization": f"Basic {self.TOKEN}"}),
                              ("no scheme", {"Authorization": self.TOKEN})):
            for method, path in (("GET", "/v1/studies"), ("GET", "/v1/schema"), ("GET", f"/v1/studies/{NO_SUCH_ID}"),
                                 ("GET", f"/v1/studies/{NO_SUCH_ID}/result"), ("DELETE", f"/v1/studies/{NO_SUCH_ID}"),
                                 ("POST", "/v1/studies")):
                with self.subTest(what, request=f"{method} {path}"):
                    body = light_study("tok") if method == "POST" else None
                    r = self.server.request(method, path, body=body, headers=dict(headers, **JSON_CT) if body else headers,
                                            token=None)
                    self.assertError(r, 401, "unauthorized", what)
                    self.assertTrue((r.header("WWW-Authenticate") or "").startswith("Bearer"), r)
                    # the message says what is wrong: no header, another scheme, or another token
                    expect = {"no token": "needs an Authorization", "basic": "not a bearer token",
                              "no scheme": "not a bearer token"}.get(what, "not this server's")
                    self.assertIn(expect, r.json()["message"], r)
        self.assertEqual(self.server.get("/v1/studies").json()["studies"], [], "an unauthorized POST made a study")

    def test_right_token(self):
        self.assertEqual(self.server.get("/v1/studies").status, 200)
        self.assertEqual(self.server.get("/v1/schema").status, 200)
        sid = self.server.submit_ok(light_study("with-token"))
        st = self.server.wait(sid, timeout=30)
        self.assertEqual(st["state"], "done")
        self.assertEqual(self.server.get(f"/v1/studies/{sid}/result").status, 200)
        self.assertError(self.server.get(f"/v1/studies/{sid}", token=None), 401, "unauthorized", "no token")
        self.assertError(self.server.get(f"/v1/studies/{sid}/result", token="x" * 20), 401, "unauthorized", "wrong")

    def test_token_before_the_body(self):
        for what, headers in (("no token", {}), ("wrong token", {"Authorization": "Bearer wrong-token-0123456789"})):
            with self.subTest(what):
                r, err, took = self.server.raw_partial_post("/v1/studies", dict(JSON_CT, **headers),
                                                            100_000_000, 2000, timeout=10)
                self.assertIsNotNone(r, f"{what}: no answer ({err}) after {took:.1f} s")
                self.assertError(r, 401, "unauthorized", what)
                self.assertLess(took, 5, f"{what}: answered after {took:.1f} s: the body was waited for")
        r, err, took = self.server.raw_partial_post(
            "/v1/studies", dict(JSON_CT, Authorization=f"Bearer {self.TOKEN}"), 100_000_000, 2000, timeout=20)
        self.assertIsNotNone(r, f"right token: no answer ({err}) after {took:.1f} s")
        self.assertError(r, 413, "payload_too_large", "right token, 100 MB over the default 1 MiB")
        self.assertEqual(self.server.get("/v1/health", token=None).status, 200)

    def refused(self, *args):
        p = subprocess.Popen([str(BIN), "serve", "--data", str(TMP / "data_refused"), *map(str, args)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                             env=ENV, cwd=TMP)
        try:
            out, err = p.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate()
            self.fail(f"silodyn serve {' '.join(map(str, args))} did not refuse to start: {out[:300]} {err[-1000:]}")
        return p.returncode, out, err

    def test_non_loopback_needs_a_token(self):
        code, out, err = self.refused("--bind", "0.0.0.0:0")
        self.assertEqual(code, 2, f"{out}\n{err}")
        self.assertIn("token", err.lower(), err)
        self.assertNotIn("listening", out)

    def test_bad_token_files(self):
        short = TMP / "short_token"
        short.write_text("  short-token \n")  # 11 characters once trimmed
        empty = TMP / "empty_token"
        empty.write_text("\n")
        for what, path in (("short", short), ("empty", empty), ("missing", TMP / "no_such_token")):
            with self.subTest(what):
                code, out, err = self.refused("--bind", "127.0.0.1:0", "--token-file", path)
                self.assertEqual(code, 2, f"{what}: {out}\n{err}")
                self.assertTrue(err.strip(), f"{what}: no message")

    def test_other_binds(self):
        s = Server("any_with_token", "--token-file", self.token_file, bind="0.0.0.0:0", token=self.TOKEN)
        try:
            self.assertEqual(s.host, "0.0.0.0")
            r = http.client.HTTPConnection("127.0.0.1", s.port, timeout=10)
            r.request("GET", "/v1/studies")
            self.assertEqual(r.getresponse().status, 401)
            r.close()
        finally:
            s.stop()
        s = Server("localhost_no_token", bind="localhost:0")
        try:
            self.assertEqual(s.get("/v1/studies").status, 200, "localhost is loopback: no token needed")
        finally:
            s.stop()


# ---------------------------------------------------------------------------------------------
# 5. Crash and restart
# ---------------------------------------------------------------------------------------------
class Restart(ServerTest):
    def setUp(self):
        self.servers = []

    def tearDown(self):
        for s in self.servers:
            s.kill()
        problems = [v for s in self.servers for v in s.violations]
        if problems:
            self.fail("answers that depart from schemas/openapi.yaml:\n  " + "\n  ".join(problems[:30]))

    def start(self, label, data):
        s = Server(label, "--threads-per-worker", 1, data=data)
        self.servers.append(s)
        return s

    def test_kill_9_then_resume(self):
        cli_result(QUICK), cli_result(TINY)  # the references, before the clock starts
        data = TMP / "data_restart"
        s1 = self.start("restart_1", data)
        a = s1.submit_ok(QUICK.read_bytes(), key="restart-quick")
        b = s1.submit_ok(TINY.read_bytes(), key="restart-tiny")
        deadline = time.monotonic() + 60
        running_since = None
        while True:
            # b read before a: two requests are no snapshot, and b may start the moment a ends;
            # b running while a, read after it, still runs is what one worker must never do
            b_state = s1.status(b)["state"]
            before = s1.status(a)
            if before["state"] == "running":
                running_since = running_since or time.monotonic()
                self.assertEqual(b_state, "queued", "one worker: the second study waits")
                if before["cases_finished"] >= 2 or time.monotonic() - running_since > 20:
                    break
            if before["state"] in FINISHED or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        s1.kill()
        if before["state"] in FINISHED:
            self.skipTest(f"quick_braking finished before the kill: {before['state']}")
        self.assertEqual(before["state"], "running", json.dumps(before))
        finished_before = {c["name"]: c for c in before["cases"] if c["state"] == "ok"}
        print(f"[kill -9 with {len(finished_before)} of 4 cases finished]", file=sys.stderr)
        self.assertFalse((data / "studies" / a / "result.h5").exists(), "a result before the study finished")
        # A checkpoint whose scene is not what this build reads from the stored study (as after
        # an upgrade that changed a default) is run again, not kept: one finished case's
        # checkpoint gets another contact precision written into its scene.
        tampered = None
        if len(finished_before) >= 2:
            for ck in sorted((data / "studies" / a / "cases").glob("*.h5")):
                with h5py.File(ck, "r+") as f:
                    name = next(iter(f["cases"].keys()))
                    if name not in finished_before:
                        continue
                    g = f["cases"][name]
                    scene = json.loads(g.attrs["scene"])
                    was = scene["solver"]["contact_precision"]
                    scene["solver"]["contact_precision"] = "double" if was == "float32" else "float32"
                    g.attrs["scene"] = json.dumps(scene)
                    tampered = name
                    break
            self.assertIsNotNone(tampered, "no checkpoint of a finished case found")

        s2 = self.start("restart_2", data)
        st = s2.status(a)
        self.assertIn(st["state"], ("queued", "running"), "a running study runs again after a crash")
        for name, c in finished_before.items():
            now = next(x for x in st["cases"] if x["name"] == name)
            self.assertEqual(now["state"], "ok", f"{name} finished before the kill")
        self.assertEqual(s2.status(b)["state"], "queued")
        self.assertError(s2.get(f"/v1/studies/{a}/result"), 409, "not_finished", "after the restart")
        deadline = time.monotonic() + 120
        while True:
            sb = s2.status(b)  # before a, as above: b may start the moment a ends
            sa = s2.status(a)
            if sa["state"] in FINISHED:
                break
            self.assertEqual(sb["state"], "queued", f"the second study started before the first finished: {sa['state']}")
            self.assertLess(time.monotonic(), deadline, "the resumed study did not finish\n" + s2.log_text())
            time.sleep(0.05)
        self.assertEqual(sa["state"], "done", json.dumps(sa))
        self.assertEqual([c["state"] for c in sa["cases"]], ["ok"] * 4)
        self.assertEqual(sa["attempts"], 2, "started twice")
        for name, c in finished_before.items():
            now = next(x for x in sa["cases"] if x["name"] == name)
            if name == tampered:
                self.assertNotEqual(now["wall_time_s"], c["wall_time_s"], f"{name}'s checkpoint held another scene: kept")
                self.assertIn("holds another scene", s2.log_text(tail=10**7))
            else:
                self.assertEqual(now["wall_time_s"], c["wall_time_s"], f"{name} was run again (kept as a checkpoint?)")
        r = s2.get(f"/v1/studies/{a}/result")
        self.assertEqual(r.status, 200, r)
        quick_bytes = r.body
        out = TMP / "restart_quick.h5"
        out.write_bytes(r.body)
        diffs = compare_files(cli_result(QUICK), out)
        if diffs:
            self.fail("the resumed study's file differs from an uninterrupted `silodyn run`:\n  " + "\n  ".join(diffs[:40]))
        sb = s2.wait(b, timeout=60)
        self.assertEqual(sb["state"], "failed")
        self.assertEqual(sb["attempts"], 1, "the queued study had not started before the kill")
        r = s2.get(f"/v1/studies/{b}/result")
        out = TMP / "restart_tiny.h5"
        out.write_bytes(r.body)
        self.assertEqual(compare_files(cli_result(TINY), out), [])
        code, took = s2.stop()
        self.assertEqual(code, 0, "SIGTERM: exit 0\n" + s2.log_text())
        self.assertLess(took, 10)

        # Finished results survive a restart.
        s3 = self.start("restart_3", data)
        self.assertEqual(s3.status(a)["state"], "done")
        self.assertEqual(s3.get(f"/v1/studies/{a}/result").body, quick_bytes, "the result changed")
        self.assertEqual([s["id"] for s in s3.get("/v1/studies").json()["studies"]], [b, a])
        s3.stop()

    def test_a_study_that_kills_the_server_three_times_fails_with_its_finished_cases(self):
        # case 0 (rigid cargo) finishes at once; the server is killed in case 1 (granular) each time
        data = TMP / "data_killer"
        d = json.loads(QUICK.read_text())
        d["name"] = "killer"
        d["sweep"] = {"grid": [{"path": "/cargo/model", "values": ["rigid", "granular"]}]}
        body = json.dumps(d).encode()
        sid = None
        for death in range(1, 4):
            s = self.start(f"killer_{death}", data)
            if sid is None:
                sid = s.submit_ok(body)
            st = s.wait(sid, lambda st: st["state"] != "queued" and [c["state"] for c in st["cases"]] == ["ok", "running"]
                        or st["state"] in FINISHED, timeout=60, poll=0.01, what="in its second case")
            s.kill()
            if st["state"] in FINISHED:
                self.skipTest(f"the study finished before kill {death}: {st['state']}")
        s = self.start("killer_4", data)
        st = s.status(sid)
        self.assertEqual(st["state"], "failed", json.dumps(st))
        self.assertIn("died while running this study", st["error"])
        self.assertEqual([c["state"] for c in st["cases"]], ["ok", "failed"])
        r = s.get(f"/v1/studies/{sid}/result")
        self.assertEqual(r.status, 200, f"no results file from the finished case's checkpoint: {r!r}\n" + s.log_text())
        out = TMP / "killer.h5"
        out.write_bytes(r.body)
        with h5py.File(out, "r") as f:
            names = list(f["cases"].keys())
            self.assertEqual(len(names), 2, names)
            by_index = sorted(names, key=lambda n: int(f["cases"][n].attrs["index"]))
            first, second = (f["cases"][n] for n in by_index)
            self.assertEqual(text(first.attrs["status"]), "ok")
            self.assertGreater(len(first["time"]), 10, "the finished case's series are in the file")
            self.assertEqual(text(second.attrs["status"]), "failed")
            self.assertIn("died while running this case", text(second.attrs["error"]))
        self.assertFalse((data / "studies" / sid / "cases").exists(), "the checkpoints stay after the results file")
        s.stop()
        # the file stays at the next start (it is not written again)
        s = self.start("killer_5", data)
        self.assertEqual(s.get(f"/v1/studies/{sid}/result").body, r.body)
        s.stop()

    def test_a_results_file_that_could_not_be_written_is_written_at_the_next_start(self):
        # a directory where result.h5 goes makes its rename fail, as a full disk makes its write
        data = TMP / "data_unwritable"
        s = self.start("unwritable_1", data)
        sid = s.submit_ok(QUICK.read_bytes())  # (its own data directory: no replay of another test's)
        s.wait(sid, lambda st: st["state"] == "running", timeout=30, poll=0.01, what="running")
        blocker = data / "studies" / sid / "result.h5"
        blocker.mkdir(parents=True)
        (blocker / "x").write_text("in the way")
        st = s.wait(sid, timeout=120)
        self.assertEqual(st["state"], "failed", json.dumps(st))
        self.assertEqual(s.get(f"/v1/studies/{sid}/result").status, 404)
        s.stop()
        s = self.start("unwritable_2", data)  # still in the way: left for the next start
        self.assertEqual(s.status(sid)["state"], "failed")
        self.assertEqual(s.get(f"/v1/studies/{sid}/result").status, 404)
        self.assertIn("trying again at the next start", s.log_text(tail=10**6))
        s.stop()
        (blocker / "x").unlink()
        blocker.rmdir()
        s = self.start("unwritable_3", data)
        r = s.get(f"/v1/studies/{sid}/result")
        self.assertEqual(r.status, 200, f"{r!r}\n" + s.log_text())
        out = TMP / "unwritable.h5"
        out.write_bytes(r.body)
        # every case had finished: the file is the one an uninterrupted run writes
        self.assertEqual(compare_files(cli_result(QUICK), out), [])
        s.stop()

    def test_sigterm_keeps_the_study_queued(self):
        data = TMP / "data_sigterm"
        s1 = self.start("sigterm_1", data)
        a = s1.submit_ok(renamed(QUICK, "sigterm"))
        s1.wait(a, lambda st: st["state"] == "running", timeout=30, what="running")
        code, took = s1.stop()
        self.assertEqual(code, 0, "SIGTERM: exit 0\n" + s1.log_text())
        self.assertLess(took, 10, "SIGTERM: slow to stop")
        s2 = self.start("sigterm_2", data)
        st = s2.status(a)
        self.assertIn(st["state"], ("queued", "running"), "an interrupted study stays queued")
        self.assertNotIn("cancelled", [c["state"] for c in st["cases"]], "interrupted, not cancelled")
        code, took = s2.stop()
        self.assertEqual(code, 0)


if __name__ == "__main__":
    unittest.main(verbosity=2)
