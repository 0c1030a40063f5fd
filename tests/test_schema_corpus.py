#!/usr/bin/python3
"""The study schema and `silodyn validate` agree on the corpus in tests/data/studies/.

- schemas/study.schema.json is a valid JSON Schema 2020-12 document;
- every file in valid/ is valid for the schema and for `silodyn validate` (exit 0);
- every file in invalid/ is invalid for both (exit 2);
- every file in invalid_semantic/ is valid for the schema but refused by `silodyn validate`
  (exit 2) with at least one output line naming a JSON pointer (containing a '/');
- `silodyn schema` prints JSON equal to schemas/study.schema.json.

Any other exit code (1, a crash, a timeout) is a failure. Mismatches are printed as a table;
the exit status is 1 if there is any.

Environment: SILODYN_BIN (the silodyn executable, required), SILODYN_SOURCE_DIR (the repository
root; default: the parent of this file's directory). `--schema-only` checks the schema half
alone (no SILODYN_BIN needed); ctest never passes it.
"""

import glob
import json
import os
import subprocess
import sys

import jsonschema

TIMEOUT_S = 120
EXIT_VALID, EXIT_INVALID = 0, 2
# directory -> (schema verdict, expected `silodyn validate` exit code)
EXPECTED = {
    "valid": (True, EXIT_VALID),
    "invalid": (False, EXIT_INVALID),
    "invalid_semantic": (True, EXIT_INVALID),
}


def source_dir():
    d = os.environ.get("SILODYN_SOURCE_DIR")
    return os.path.abspath(d) if d else os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_schema(root):
    with open(os.path.join(root, "schemas", "study.schema.json"), encoding="utf-8") as f:
        return json.load(f)


def corpus(root):
    base = os.path.join(root, "tests", "data", "studies")
    files = []
    for kind in EXPECTED:
        found = sorted(glob.glob(os.path.join(base, kind, "*.json")))
        if not found:
            raise SystemExit("FAIL: no study files in %s" % os.path.join(base, kind))
        files += [(kind, f) for f in found]
    return files


def schema_verdict(validator, path):
    """(valid?, first error as 'pointer: message' or '')."""
    with open(path, encoding="utf-8") as f:
        doc = json.load(f)
    errors = sorted(validator.iter_errors(doc), key=lambda e: list(e.absolute_path))
    if not errors:
        return True, ""
    e = errors[0]
    pointer = "/" + "/".join(str(p) for p in e.absolute_path)
    return False, "%s: %s" % (pointer, e.message[:100])


def run_silodyn(binary, args, cwd):
    """(exit code or None, combined output, note). None means it did not exit normally."""
    try:
        p = subprocess.run([binary] + args, cwd=cwd, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return None, "", "timeout after %d s" % TIMEOUT_S
    except OSError as e:
        return None, "", "cannot run: %s" % e
    out = p.stdout.decode("utf-8", "replace") + p.stderr.decode("utf-8", "replace")
    if p.returncode < 0:
        return None, out, "killed by signal %d" % -p.returncode
    return p.returncode, out, ""


def first_line(text):
    for line in text.splitlines():
        if line.strip():
            return line.strip()[:100]
    return ""


def main(argv):
    schema_only = "--schema-only" in argv
    binary_requested, problems_pending = not schema_only, False
    root = source_dir()
    problems = []  # (file, expected, schema, silodyn, detail)

    # 1. the schema itself
    schema = load_schema(root)
    try:
        jsonschema.Draft202012Validator.check_schema(schema)
    except jsonschema.exceptions.SchemaError as e:
        print("FAIL: schemas/study.schema.json is not a valid 2020-12 schema: %s" % e.message)
        return 1
    if schema.get("$schema") != "https://json-schema.org/draft/2020-12/schema":
        problems.append(("schemas/study.schema.json", "2020-12 $schema", "", "", "wrong $schema"))
    validator = jsonschema.Draft202012Validator(schema)

    binary = os.environ.get("SILODYN_BIN")
    if not schema_only:
        if not binary:
            print("FAIL: SILODYN_BIN is not set; it must name the silodyn executable "
                  "(ctest sets it; by hand: SILODYN_BIN=build/bin/silodyn %s, "
                  "or pass --schema-only for the schema half alone)" % argv[0])
            return 1
        if not (os.path.isfile(binary) and os.access(binary, os.X_OK)):
            print("FAIL: SILODYN_BIN=%s is not an executable file" % binary)
            return 1

    # CLI usage errors also exit 2, so a silodyn without `validate` would seem to refuse every
    # file in invalid/: make sure both subcommands exist before trusting the exit codes.
    if not schema_only:
        code, out, note = run_silodyn(binary, ["--help"], root)
        listed = set(out.split())
        missing = [c for c in ("validate", "schema") if c not in listed]
        if code != 0 or missing:
            print("FAIL: %s --help (exit %s) does not list the subcommand(s) %s; "
                  "the corpus was checked against the schema only"
                  % (binary, code, ", ".join(missing) or "?"))
            schema_only, problems_pending = True, True
        else:
            problems_pending = False

    # 2. `silodyn schema` prints the same schema
    if not schema_only:
        code, out, note = run_silodyn(binary, ["schema"], root)
        if code != 0:
            problems.append(("(silodyn schema)", "exit 0 + the schema", "", "exit %s" % code,
                             note or first_line(out)))
        else:
            try:
                printed = json.loads(out)
            except ValueError as e:
                problems.append(("(silodyn schema)", "JSON", "", "exit 0", "not JSON: %s" % e))
            else:
                if printed != schema:
                    problems.append(("(silodyn schema)", "= schemas/study.schema.json", "",
                                     "exit 0", "printed JSON differs from the file"))

    # 3. the corpus
    files = corpus(root)
    counts = {k: 0 for k in EXPECTED}
    for kind, path in files:
        counts[kind] += 1
        name = os.path.join(kind, os.path.basename(path))
        want_schema, want_code = EXPECTED[kind]
        expected = "%s / exit %d" % ("schema-valid" if want_schema else "schema-invalid", want_code)
        try:
            ok, why = schema_verdict(validator, path)
        except ValueError as e:
            problems.append((name, expected, "not JSON", "", str(e)[:100]))
            continue
        schema_txt = "valid" if ok else "invalid"
        details = []
        bad = ok != want_schema
        if bad:
            details.append("schema: " + (why or "accepted"))
        silodyn_txt = "-"
        if not schema_only:
            code, out, note = run_silodyn(binary, ["validate", os.path.abspath(path)], root)
            silodyn_txt = "exit %s" % code if code is not None else "no exit"
            if code != want_code:
                bad = True
                details.append("silodyn: " + (note or first_line(out) or "(no output)"))
            elif code == EXIT_INVALID and not out.strip():
                bad = True
                details.append("silodyn: refused without saying why (no output)")
            elif kind == "invalid_semantic" and not any("/" in l for l in out.splitlines()):
                bad = True
                details.append("silodyn: no output line names a JSON pointer")
        if bad:
            problems.append((name, expected, schema_txt, silodyn_txt, "; ".join(details)))

    summary = ", ".join("%d %s" % (counts[k], k) for k in EXPECTED)
    what = "schema only" if schema_only else "schema and %s" % binary
    if binary_requested and problems_pending:
        problems.append(("(silodyn --help)", "validate and schema listed", "", "", "missing"))
    if not problems:
        print("OK: %s agree on %d files (%s)" % (what, len(files), summary))
        return 0
    head = ("file", "expected", "schema", "silodyn", "detail")
    rows = [head] + [tuple(str(c) for c in p) for p in problems]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    print("FAIL: %d mismatches (%s; checked %s)" % (len(problems), what, summary))
    for r in rows:
        print("  " + "  ".join(r[i].ljust(widths[i]) for i in range(4)) + "  " + r[4])
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
