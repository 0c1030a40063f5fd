openapi: 3.1.0
jsonSchemaDialect: https://json-schema.org/draft/2020-12/schema
info:
  title: silodyn HTTP service
  version: 0.1.0
  summary: Submit silodyn studies, follow them, fetch their results files.
  description: |
    `silodyn serve --data DIR` runs studies (schemas/study.md) submitted over HTTP, one queue
    in SQLite (DIR/silodyn.db), results and per-case checkpoints in DIR/studies/<id>/, the
    settled-bed cache in DIR/beds. A study's results file is the one `silodyn run` writes for
    the same study (schemas/results.md), equal in every dataset and attribute except the
    timing fields (root `created_utc`; `wall_time_s`, `maneuver_wall_time_s` and
    `particle_steps_per_s` in case attributes, `wall_time_s` and `particle_steps_per_s` in
    `/study/summary`).

    Command: `silodyn serve --data DIR [--bind HOST:PORT] [--workers N]
    [--threads-per-worker N] [--token-file F] [--max-body-bytes B] [--max-cases N]
    [--max-particle-steps X] [--max-output-bytes B] [--http-threads N]`. `--bind` defaults to 127.0.0.1:8080; port 0
    picks a free port. The first stdout line is
    `silodyn serve: listening on http://HOST:PORT (data DIR)`; logs go to stderr. Binding
    anything but a loopback address (127.0.0.0/8, ::1, localhost) needs `--token-file` (else
    exit 2). The token file holds one bearer token of at least 16 characters (whitespace
    trimmed). With a token, every route except `GET /v1/health` needs
    `Authorization: Bearer <token>`; the token is checked before a request body is read.
    SIGTERM / SIGINT: the server stops accepting, interrupts running studies (they stay
    queued and resume on the next start) and exits 0.

    Durability: after a crash (kill -9) and a restart on the same data directory, queued
    studies stay queued, running ones run again without rerunning their finished cases,
    finished results are intact, and a half-written result is never served.

    Every error is `application/json` with an `Error` body. Unknown routes answer 404
    `not_found`; a known route with another method answers 405 `method_not_allowed` with an
    `Allow` header; a body over `--max-body-bytes` (default 1048576) answers 413
    `payload_too_large`. Both apply to every route and are not repeated per operation.
  license:
    name: see the repository
servers:
  - url: http://127.0.0.1:8080
    description: the default --bind
security:
  - bearer: []
tags:
  - name: service
  - name: studies
paths:
  /v1/health:
    get:
      tags: [service]
      operationId: getHealth
      summary: Liveness; never needs a token.
      security: []
      responses:
        "200":
          description: The server is up.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Health"}
        default: {$ref: "#/components/responses/Error"}
  /v1/schema:
    get:
      tags: [service]
      operationId: getStudySchema
      summary: The study JSON Schema, the same bytes as `silodyn schema` (schemas/study.schema.json).
      responses:
        "200":
          description: The JSON Schema (2020-12) of a study file.
          content:
            application/schema+json:
              schema:
                description: A JSON Schema document (schemas/study.schema.json).
                type: object
        "401": {$ref: "#/components/responses/Unauthorized"}
        default: {$ref: "#/components/responses/Error"}
  /v1/studies:
    get:
      tags: [studies]
      operationId: listStudies
      summary: The studies, newest first, a page at a time.
      parameters:
        - $ref: "#/components/parameters/Limit"
        - $ref: "#/components/parameters/Before"
      responses:
        "200":
          description: One page of studies (status objects without `cases`).
          content:
            application/json:
              schema: {$ref: "#/components/schemas/StudyList"}
        "400":
          description: "`bad_query`: limit out of 1..200 or not an integer, `before` not the id of a listed study, an unknown parameter."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        default: {$ref: "#/components/responses/Error"}
    post:
      tags: [studies]
      operationId: submitStudy
      summary: Submit a study; it is validated, queued and run.
      description: |
        The body is a study file (schemas/study.md), validated as `silodyn validate` does. A
        submitted study cannot name files on the server: a vehicle given as a file path or a
        mesh tank's `stl_file` is an `invalid_study` problem at its pointer (vehicles by name,
        such as `paper_truck`, and inline vehicle objects are fine). The study must also fit
        the server's budget (`--max-cases`, checked before any case is read;
        `--max-particle-steps`: estimated particles x DEM
        steps summed over the cases, counting for every case with particles, granular or rigid
        from the settled bed, the settle at its `max_time_s` and for granular cargo the
        maneuver at its `max_time_s`; `--max-output-bytes`, default 2e9: the series, a row of at
        most 512 bytes per `outputs.interval_s` or per step when that is longer, and the
        snapshots, 28 bytes per particle each, summed over the cases: a running case holds its
        series in memory), else 422 `over_budget` with `limits` giving each found and allowed value. The body must be JSON with no key
        twice in one object, nested at most 64 deep, numbers within a double's range (else 400
        `malformed_json`).
        The Content-Type is `application/json` or absent; any other media type answers 415
        `unsupported_media_type`.
      parameters:
        - $ref: "#/components/parameters/IdempotencyKey"
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "study.schema.json"}
      responses:
        "202":
          description: |
            Accepted and queued (or, with a replayed Idempotency-Key, the study submitted
            before with the same key and body). The body is the study's status object and
            `notes`: the settings the study gives that have no effect (a Hertz law's
            `k_n_N_m`, a mass for cargo `none`, ...), each with the pointer where it was
            written; empty when there are none. The study runs as given.
          headers:
            Location: {$ref: "#/components/headers/Location"}
            Idempotent-Replayed: {$ref: "#/components/headers/IdempotentReplayed"}
          content:
            application/json:
              schema:
                allOf:
                  - {$ref: "#/components/schemas/Status"}
                  - type: object
                    required: [notes]
                    properties:
                      notes:
                        type: array
                        items:
                          type: object
                          required: [pointer, note]
                          properties:
                            pointer: {type: string, description: "JSON pointer into the submitted study"}
                            note: {type: string}
        "400":
          description: "`malformed_json` (not JSON), `invalid_study` (with `problems`) or `bad_idempotency_key`."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "413": {$ref: "#/components/responses/PayloadTooLarge"}
        "415":
          description: "`unsupported_media_type`: a Content-Type other than application/json."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "422":
          description: "`over_budget` (with `limits`) or `idempotency_key_reused` (the key was used with another body)."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "411":
          description: "`length_required`: the body was sent chunked (Transfer-Encoding); send it with Content-Length."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        default: {$ref: "#/components/responses/Error"}
  /v1/studies/{id}:
    parameters:
      - $ref: "#/components/parameters/StudyId"
    get:
      tags: [studies]
      operationId: getStudy
      summary: A study's status, with its cases.
      responses:
        "200":
          description: The status object.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Status"}
        "400": {$ref: "#/components/responses/BadId"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/StudyNotFound"}
        default: {$ref: "#/components/responses/Error"}
    delete:
      tags: [studies]
      operationId: deleteStudy
      summary: Cancel a queued or running study; delete a finished one.
      responses:
        "202":
          description: |
            The study was queued or running and is cancelled. The status object says
            `cancelled` once its worker has stopped and may briefly still say `running`.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Status"}
        "204":
          description: The study was done, failed or cancelled and is deleted (GET afterwards answers 404 `study_not_found`).
        "400": {$ref: "#/components/responses/BadId"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/StudyNotFound"}
        default: {$ref: "#/components/responses/Error"}
  /v1/studies/{id}/result:
    parameters:
      - $ref: "#/components/parameters/StudyId"
    get:
      tags: [studies]
      operationId: getResult
      summary: The results file (HDF5, schemas/results.md).
      description: |
        Available when the study is done, failed or cancelled and a file was written: the
        file `silodyn run` writes for the same study, equal except the timing fields. One byte
        range (`Range: bytes=FIRST-[LAST]` or `bytes=-SUFFIX`, to resume a download) answers
        206 with that part; several ranges in one header answer 200 with the whole file; a
        range that starts at or after the file's end answers 416.
      parameters:
        - name: Range
          in: header
          required: false
          schema: {type: string}
      responses:
        "200":
          description: The results file.
          headers:
            Content-Disposition: {$ref: "#/components/headers/ContentDisposition"}
          content:
            application/x-hdf5:
              schema:
                type: string
                contentMediaType: application/x-hdf5
        "206":
          description: The byte range asked for, of the results file.
          headers:
            Content-Range: {required: true, schema: {type: string, pattern: "^bytes [0-9]+-[0-9]+/[0-9]+$"}}
          content:
            application/x-hdf5:
              schema:
                type: string
                contentMediaType: application/x-hdf5
        "416":
          description: "`range_not_satisfiable`: the range lies outside the file, or the Range header cannot be read."
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
        "400": {$ref: "#/components/responses/BadId"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFoundOrNoResult"}
        "409": {$ref: "#/components/responses/NotFinished"}
        default: {$ref: "#/components/responses/Error"}
  /v1/studies/{id}/summary:
    parameters:
      - $ref: "#/components/parameters/StudyId"
    get:
      tags: [studies]
      operationId: getSummary
      summary: The result's summary, the same JSON as `silodyn inspect --json`.
      responses:
        "200":
          description: The summary of the results file.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Summary"}
        "400": {$ref: "#/components/responses/BadId"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFoundOrNoResult"}
        "409": {$ref: "#/components/responses/NotFinished"}
        default: {$ref: "#/components/responses/Error"}

components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: The token of `--token-file`. Without `--token-file` (loopback only) no token is needed.

  parameters:
    StudyId:
      name: id
      in: path
      required: true
      description: A study id, generated by the server. Anything else in this position answers 400 `bad_id`.
      schema: {$ref: "#/components/schemas/Id"}
    Limit:
      name: limit
      in: query
      required: false
      description: Studies per page (else 400 `bad_query`).
      schema: {type: integer, minimum: 1, maximum: 200, default: 50}
    Before:
      name: before
      in: query
      required: false
      description: Only studies submitted before this one (the `next` link carries it).
      schema: {$ref: "#/components/schemas/Id"}
    IdempotencyKey:
      name: Idempotency-Key
      in: header
      required: false
      description: |
        1 to 200 visible ASCII characters (else 400 `bad_idempotency_key`). The same key with
        the same body returns the same study again (202, same id, `Idempotent-Replayed: true`);
        the same key with another body answers 422 `idempotency_key_reused`. An empty header
        is the same as none.
      schema: {type: string, pattern: "^[!-~]{1,200}$"}

  headers:
    Location:
      description: The study's URL, `/v1/studies/<id>`.
      required: true
      schema: {type: string, pattern: "^/v1/studies/[0-9a-f]{24}$"}
    IdempotentReplayed:
      description: "`true` when the response replays an earlier submission with the same Idempotency-Key."
      required: false
      schema: {type: string, enum: ["true"]}
    ContentDisposition:
      description: '`attachment; filename="<study name>.h5"`.'
      required: true
      schema: {type: string, pattern: "^attachment; filename=\"[A-Za-z0-9._-]{1,64}\\.h5\"$"}
    WWWAuthenticate:
      description: "`Bearer` (possibly with parameters)."
      required: true
      schema: {type: string, pattern: "^Bearer"}

  responses:
    Error:
      description: Any other error (`not_found`, `method_not_allowed`, `payload_too_large`, `internal`, `bad_request`, ...).
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    Unauthorized:
      description: "`unauthorized`: the token is missing or wrong (checked before the body is read)."
      headers:
        WWW-Authenticate: {$ref: "#/components/headers/WWWAuthenticate"}
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    BadId:
      description: "`bad_id`: the id is not 24 lowercase hex characters."
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    StudyNotFound:
      description: "`study_not_found`: no study has this id (never existed, or deleted)."
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    NotFoundOrNoResult:
      description: "`study_not_found`, or `no_result`: the study finished without a results file (e.g. cancelled before any case ran)."
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    NotFinished:
      description: "`not_finished`: the study is queued or running."
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    PayloadTooLarge:
      description: "`payload_too_large`: the body is over `--max-body-bytes`."
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}

  schemas:
    Id:
      type: string
      pattern: "^[0-9a-f]{24}$"
      examples: ["65a1f3c2b4d5e6f708192a3b"]
    Timestamp:
      description: UTC, ISO 8601.
      type: string
      pattern: "^\\d{4}-\\d\\d-\\d\\dT\\d\\d:\\d\\d:\\d\\d(\\.\\d+)?Z$"
    Health:
      type: object
      required: [status, version]
      properties:
        status: {const: ok}
        version: {type: string, pattern: "^\\d+\\.\\d+\\.\\d+"}
    StudyState:
      description: "`done`: every case ok; `failed`: some case failed or was refused, the study could not be written, or the server died running it three times (`error` says which; the last two get their results file, with the cases that finished, when the server next starts); `cancelled`: DELETE while queued or running."
      type: string
      enum: [queued, running, done, failed, cancelled]
    CaseState:
      description: "`refused`: the case's scene was refused when the study was read (`\"invalid_cases\": \"record\"`, schemas/study.md); it is never run and `error` lists its problems (pointer, found, allowed)."
      type: string
      enum: [pending, running, ok, failed, cancelled, refused]
    Links:
      type: object
      required: [self, result, summary]
      properties:
        self: {type: string, pattern: "^/v1/studies/[0-9a-f]{24}$"}
        result: {type: string, pattern: "^/v1/studies/[0-9a-f]{24}/result$"}
        summary: {type: string, pattern: "^/v1/studies/[0-9a-f]{24}/summary$"}
    StudyHeader:
      description: A study's status without its cases (the items of a list).
      type: object
      required: [id, name, state, submitted_utc, started_utc, finished_utc, case_count,
                 cases_finished, cases_failed, cases_refused, attempts, error, wall_time_s, simulated_s, links]
      properties:
        id: {$ref: "#/components/schemas/Id"}
        name: {type: string, pattern: "^[A-Za-z0-9._-]{1,64}$"}
        state: {$ref: "#/components/schemas/StudyState"}
        submitted_utc: {$ref: "#/components/schemas/Timestamp"}
        started_utc:
          description: When a worker first started it; null while queued.
          oneOf: [{$ref: "#/components/schemas/Timestamp"}, {type: "null"}]
        finished_utc:
          description: null until done, failed or cancelled.
          oneOf: [{$ref: "#/components/schemas/Timestamp"}, {type: "null"}]
        case_count: {type: integer, minimum: 1}
        cases_finished: {type: integer, minimum: 0, description: cases ok, failed or refused}
        cases_failed: {type: integer, minimum: 0}
        cases_refused: {type: integer, minimum: 0, description: cases whose scene was refused (never run)}
        attempts:
          description: How many times a worker started the study (a restart after a crash adds one).
          type: integer
          minimum: 0
        error: {type: string, description: '"" if none.'}
        wall_time_s: {type: number, minimum: 0}
        simulated_s: {type: number, minimum: 0}
        links: {$ref: "#/components/schemas/Links"}
    Case:
      type: object
      required: [index, name, state, simulated_s, end_s, wall_time_s, error]
      properties:
        index: {type: integer, minimum: 0}
        name: {type: string, pattern: "^[A-Za-z0-9._-]{1,128}$"}
        state: {$ref: "#/components/schemas/CaseState"}
        simulated_s: {type: number, minimum: 0, description: maneuver time simulated so far}
        end_s: {type: number, minimum: 0, description: the maneuver's end time (max_time_s or duration)}
        stage:
          type: string
          enum: [settle, maneuver]
          description: >-
            Only while the case runs and has reported: "settle" while it settles its granular bed
            (before the maneuver; a bed from the cache has no such stage), then "maneuver".
        settled_s: {type: number, minimum: 0, description: 'with stage "settle": settling time simulated so far (it gives up at solver.settle.max_time_s)'}
        wall_time_s: {type: number, minimum: 0}
        error: {type: string, description: '"" if none.'}
    Status:
      description: A study's status object, with its cases in case order.
      allOf:
        - $ref: "#/components/schemas/StudyHeader"
        - type: object
          required: [cases]
          properties:
            cases:
              type: array
              items: {$ref: "#/components/schemas/Case"}
    StudyList:
      type: object
      required: [studies, next]
      properties:
        studies:
          type: array
          items:
            allOf:
              - $ref: "#/components/schemas/StudyHeader"
              - not: {required: [cases]}
        next:
          description: The next page, or null on the last one.
          oneOf:
            - {type: string, pattern: "^/v1/studies\\?limit=[0-9]+&before=[0-9a-f]{24}$"}
            - {type: "null"}
    Summary:
      description: The JSON `silodyn inspect --json` prints for the result.
      type: object
      required: [study, case_count, created_utc, silodyn_version, cases]
      properties:
        study: {type: string}
        case_count: {type: integer, minimum: 1}
        created_utc: {type: string}
        silodyn_version: {type: string}
        cases:
          type: array
          items:
            type: object
            required: [name, status, error, components, metrics, wall_time_s, particle_steps_per_s]
            properties:
              name: {type: string}
              status: {type: string, enum: [ok, failed, cancelled, refused]}
              error: {type: string}
              components: {type: array, items: {type: string}}
              wall_time_s: {type: number}
              particle_steps_per_s: {type: number}
              metrics:
                type: object
                additionalProperties:
                  type: object
                  required: [units, value]
                  properties:
                    units: {type: string}
                    value: {type: number}
    ErrorCode:
      type: string
      enum: [malformed_json, invalid_study, bad_id, bad_query, bad_idempotency_key, unauthorized,
             study_not_found, not_found, no_result, method_not_allowed, not_finished,
             payload_too_large, unsupported_media_type, over_budget, idempotency_key_reused,
             internal, bad_request, length_required, range_not_satisfiable, http_error]
      description: |
        HTTP status per code: malformed_json, invalid_study, bad_id, bad_query,
        bad_idempotency_key, bad_request (a request httplib could not read) 400; unauthorized 401; study_not_found, not_found, no_result 404;
        method_not_allowed 405; not_finished 409; length_required 411; payload_too_large 413;
        unsupported_media_type 415; range_not_satisfiable 416; over_budget,
        idempotency_key_reused 422; internal 500; http_error any other status httplib itself
        answers (its message gives the status).
    Error:
      description: Every error body; invalid_study adds `problems`, over_budget adds `limits`.
      type: object
      required: [code, message]
      allOf:
        - if: {properties: {code: {const: invalid_study}}, required: [code]}
          then: {required: [problems], properties: {problems: {minItems: 1}}}
        - if: {properties: {code: {const: over_budget}}, required: [code]}
          then: {required: [limits]}
      properties:
        code: {$ref: "#/components/schemas/ErrorCode"}
        message: {type: string, minLength: 1}
        problems:
          description: invalid_study only.
          type: array
          items: {$ref: "#/components/schemas/Problem"}
        limits:
          description: over_budget only.
          $ref: "#/components/schemas/BudgetLimits"
    Problem:
      description: One problem of a refused study, as `silodyn validate` lists them.
      type: object
      required: [pointer, found, allowed]
      properties:
        pointer: {type: string, description: "JSON pointer (RFC 6901) into the submitted study; \"\" is the whole document"}
        found: {type: string}
        allowed: {type: string}
    BudgetLimit:
      type: object
      required: [found, allowed]
      properties:
        found: {type: number, minimum: 0}
        allowed: {type: number, minimum: 0}
    BudgetLimits:
      description: >-
        The limits checked: `cases` always; `particle_steps` and `output_bytes` too unless the
        case count alone was over its limit (then no case was read).
      type: object
      required: [cases]
      properties:
        cases: {$ref: "#/components/schemas/BudgetLimit"}
        particle_steps: {$ref: "#/components/schemas/BudgetLimit"}
        output_bytes: {$ref: "#/components/schemas/BudgetLimit"}
