// silodyn serve: the HTTP study service (schemas/openapi.yaml, service/server/README.md).
//
// Studies are submitted as JSON, validated as `silodyn validate` does, queued durably in
// SQLite (job_store.hpp) and run by a worker pool in this process (workers.hpp) through the
// same engine code as `silodyn run`; results come back as the same HDF5 file.
//
// Safe by default: loopback unless a bearer token is configured; bounded bodies, timeouts and
// connection threads; ids generated here and checked on every route.
#pragma once

#include <cstddef>
#include <string>

namespace silodyn::server {

struct ServeOptions {
  std::string data_dir;                 // required: database, studies, bed cache
  std::string bind = "127.0.0.1:8080";  // HOST:PORT ([v6]:PORT); port 0 picks a free one
  std::string token_file;               // bearer token (required for a non-loopback bind)
  int workers = 1;                      // studies run at once
  int threads_per_worker = 0;           // 0: cores / workers
  int http_threads = 32;                // connection threads (an idle connection holds one)
  size_t max_body_bytes = 1 << 20;      // larger request bodies: 413
  int max_cases = 1000;                 // budget per study (422 above)
  double max_particle_steps = 1e11;     // budget per study: estimated particles x DEM steps
  double max_output_bytes = 2e9;        // budget per study: estimated series and snapshots, bytes
  std::string version;                  // reported by /v1/health and written into results
};

// Runs until SIGINT or SIGTERM, then stops taking requests, interrupts running studies (they
// resume on the next start) and returns 0. Throws silodyn::Error for options that cannot work
// (no token for a public bind, a data directory that cannot be written, a port in use).
int serve(const ServeOptions& options);

}  // namespace silodyn::server
