# silodyn image: the `silodyn` executable on Debian 12, running the HTTP study service by
# default. Build from the repository root (the context is the whole tree; .dockerignore keeps
# build trees and results out):
#
#   docker build -f deploy/Dockerfile -t silodyn:0.1.0 .
#   docker run -d --name silodyn -p 127.0.0.1:8080:8080 -v silodyn-data:/data \
#     -v "$PWD/silodyn-token:/run/secrets/silodyn-token:ro" silodyn:0.1.0
#   docker run --rm -v "$PWD:/work" -w /work silodyn:0.1.0 run studies/quick_braking.json -o quick.h5
#
# The token file: one line, at least 16 characters, readable by uid 10001 (see deploy/README.md).
# Other commands: `docker run --rm silodyn:0.1.0 --help`.

# The Debian packages the binary needs at run time: the packages that own the libraries the
# build-stage check below finds in `readelf -d bin/silodyn` (NEEDED), apart from libc6,
# libstdc++6 and libgcc-s1, which every Debian image has. The build fails if this list misses one.
ARG RUNTIME_PACKAGES="libtbb12 libhdf5-103-1 libhdf5-hl-100 libsqlite3-0 libcpp-httplib0.11 libspdlog1.10 libfmt9"

# ---- build ---------------------------------------------------------------------------------
FROM debian:bookworm AS build
ARG RUNTIME_PACKAGES
# Parallel build jobs (docker build --build-arg JOBS=8 ...).
ARG JOBS=2
WORKDIR /src
# The build packages first (their own layer, reused while deploy/dev.sh is unchanged).
COPY deploy/dev.sh deploy/dev.sh
RUN deploy/dev.sh setup && rm -rf /var/lib/apt/lists/*
COPY . .
# A portable build (no -march=native: the image runs on any x86-64), without the test suites,
# installed under /usr into /stage: /stage/usr/bin/silodyn, /stage/usr/share/silodyn/...
RUN cmake -S . -B /build -DCMAKE_BUILD_TYPE=Release -DSILODYN_NATIVE=OFF -DSILODYN_BUILD_TESTS=OFF \
 && cmake --build /build -j"${JOBS}" \
 && DESTDIR=/stage cmake --install /build --prefix /usr
# Every shared library the binary links must come from RUNTIME_PACKAGES (or the base image).
RUN set -eu; bin=/stage/usr/bin/silodyn; missing=""; \
    for lib in $(readelf -d "$bin" | sed -n 's/.*Shared library: \[\(.*\)\]/\1/p'); do \
      path=$(ldd "$bin" | awk -v l="$lib" '$1 == l && $2 == "=>" { print $3 }'); \
      [ -n "$path" ] || { echo "runtime check: $lib not found by ldd" >&2; exit 1; }; \
      pkg=$(dpkg -S "$path" 2>/dev/null || dpkg -S "$(readlink -f "$path")" 2>/dev/null || dpkg -S "/usr$path"); \
      pkg=${pkg%%:*}; \
      case " $RUNTIME_PACKAGES libc6 libstdc++6 libgcc-s1 " in \
        *" $pkg "*) echo "runtime check: $lib -> $pkg" ;; \
        *) echo "runtime check: $lib -> $pkg is not in RUNTIME_PACKAGES" >&2; missing="$missing $pkg" ;; \
      esac; \
    done; \
    [ -z "$missing" ] || { echo "add to RUNTIME_PACKAGES in deploy/Dockerfile:$missing" >&2; exit 1; }

# ---- runtime -------------------------------------------------------------------------------
FROM debian:bookworm-slim
ARG RUNTIME_PACKAGES
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends ${RUNTIME_PACKAGES} \
 && rm -rf /var/lib/apt/lists/*
# A fixed uid/gid, so volumes, Kubernetes' runAsUser/fsGroup and host bind mounts can be set
# up for it. Home is /data (the volume).
RUN groupadd --gid 10001 silodyn \
 && useradd --uid 10001 --gid 10001 --home-dir /data --no-create-home --shell /usr/sbin/nologin silodyn \
 && mkdir -p /data \
 && chown 10001:10001 /data \
 && chmod 0750 /data
COPY --from=build /stage/usr/ /usr/
# The image runs: it links, and a vehicle by name resolves to /usr/share/silodyn/vehicles
# (the build tree is not in this image).
RUN silodyn schema > /dev/null \
 && printf '%s' '{"name":"image-check","base":{"vehicle":"paper_truck","cargo":{"model":"none"},"maneuver":{"type":"braking","speed_m_s":5}}}' > /tmp/check.json \
 && silodyn validate /tmp/check.json \
 && rm /tmp/check.json
# Settled beds of `silodyn run` in the container go to the volume too (silodyn serve keeps its
# own in /data/beds).
ENV SILODYN_CACHE_DIR=/data/beds
USER 10001:10001
WORKDIR /data
VOLUME /data
EXPOSE 8080
# No curl in the slim image: bash's /dev/tcp asks GET /v1/health (no token needed). Only
# meaningful for the default command (port 8080).
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
  CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /v1/health HTTP/1.0\\r\\nHost: localhost\\r\\n\\r\\n' >&3 && head -n 1 <&3 | grep -q ' 200 '"]
ENTRYPOINT ["silodyn"]
CMD ["serve", "--data", "/data", "--bind", "0.0.0.0:8080", "--token-file", "/run/secrets/silodyn-token"]
