#!/usr/bin/env bash
# silodyn developer entry point.
#   deploy/dev.sh setup          install the Debian packages the project needs (apt-get, as root)
#   deploy/dev.sh build          setup + configure + build the Release tree in build/ (build/bin/silodyn)
#   deploy/dev.sh test           setup + build + every test (ctest: C++ and Python)
#   deploy/dev.sh run STUDY.json setup + build + run a study file (silodyn run; STUDY.json and
#                                -o are taken from the directory dev.sh was called from)
# Environment: SILODYN_NATIVE=OFF for a portable build, SILODYN_WERROR=ON to fail on warnings,
# JOBS=N for parallel build jobs (default: nproc).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
caller="$PWD"
cd "$here"

packages=(
  g++ cmake make pkg-config
  libeigen3-dev libtbb-dev libhdf5-dev libcpp-httplib-dev nlohmann-json3-dev
  libgtest-dev libgmock-dev libbenchmark-dev libcli11-dev libspdlog-dev libsqlite3-dev
  python3 python3-h5py python3-numpy python3-matplotlib python3-jsonschema
  python3-xarray python3-h5netcdf python3-yaml
)

setup() {
  local missing=()
  for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -eq 0 ]; then
    return 0
  fi
  echo "dev.sh: installing missing packages: ${missing[*]}"
  local sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
}

build() {
  cmake -S . -B build -DCMAKE_BUILD_TYPE=Release \
    -DSILODYN_NATIVE="${SILODYN_NATIVE:-ON}" -DSILODYN_WERROR="${SILODYN_WERROR:-OFF}" >/dev/null
  cmake --build build -j "${JOBS:-$(nproc)}"
}

cmd="${1:-}"
case "$cmd" in
  setup) setup ;;
  build) setup; build ;;
  test)
    setup
    build
    ctest --test-dir build --output-on-failure -j "${JOBS:-$(nproc)}"
    ;;
  run)
    shift
    [ $# -ge 1 ] || { echo "usage: deploy/dev.sh run STUDY.json [silodyn run options]" >&2; exit 2; }
    setup
    build
    cd "$caller"  # (relative paths are the caller's; results/ is made there)
    exec "$here/build/bin/silodyn" run "$@"
    ;;
  -h|--help)
    sed -n '2,9p' "$here/deploy/dev.sh" | sed 's/^# \{0,1\}//'
    ;;
  *)
    echo "usage: deploy/dev.sh setup|build|test|run STUDY.json (deploy/dev.sh --help)" >&2
    exit 2
    ;;
esac
