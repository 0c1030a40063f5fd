// silodyn serve: the HTTP study service (service/server/README.md, schemas/openapi.yaml).
#include <iostream>
#include <memory>

#include "commands.hpp"
#include "core/core.hpp"
#include "server/server.hpp"

namespace silodyn::cli {

void register_serve(CLI::App& app) {
  auto o = std::make_shared<server::ServeOptions>();
  auto* serve = app.add_subcommand("serve", "Run the HTTP study service (REST API under /v1, schemas/openapi.yaml)");
  serve->add_option("--data", o->data_dir, "data directory: job database, study results, bed cache")->required();
  serve->add_option("--bind", o->bind, "HOST:PORT to listen on (port 0: any free port); a non-loopback host needs --token-file")
      ->capture_default_str();
  serve->add_option("--workers", o->workers, "studies run at once")->capture_default_str()->check(CLI::Range(1, 256));
  serve->add_option("--threads-per-worker", o->threads_per_worker, "threads per study (default: cores / workers)")
      ->check(CLI::Range(1, 1024));
  serve->add_option("--token-file", o->token_file, "file holding the bearer token clients must send (>= 16 characters)");
  serve->add_option("--http-threads", o->http_threads, "connection threads")->capture_default_str()->check(CLI::Range(1, 1024));
  serve->add_option("--max-body-bytes", o->max_body_bytes, "largest accepted request body (413 above)")
      ->capture_default_str()->check(CLI::Range(size_t(1024), size_t(1) << 30));
  serve->add_option("--max-cases", o->max_cases, "largest accepted study, in cases (422 above)")
      ->capture_default_str()->check(CLI::Range(1, 1000000));
  serve->add_option("--max-particle-steps", o->max_particle_steps,
                    "largest accepted study, in estimated particles x DEM steps over all cases (422 above)")
      ->capture_default_str()->check(CLI::PositiveNumber);
  serve->add_option("--max-output-bytes", o->max_output_bytes,
                    "largest accepted study, in estimated bytes of series and snapshots over all cases (422 above): "
                    "a case holds its series in memory until it ends")
      ->capture_default_str()->check(CLI::PositiveNumber);
  serve->callback([o] {
    o->version = SILODYN_VERSION;
    try {
      exit_code = server::serve(*o);
    } catch (const Error& e) {
      std::cerr << "silodyn serve: " << e.what() << "\n";
      exit_code = 2;
    }
  });
}

}  // namespace silodyn::cli
