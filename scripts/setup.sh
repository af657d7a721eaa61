#!/usr/bin/env bash
# Prepare the project's virtual environment (.venv); `make setup` runs this.
#
#   1. create .venv with python3.11 (recreated if it holds another Python version);
#   2. pip install -r requirements.txt          (only when requirements.txt changed);
#   3. build msg_defs/ (iann_mppi_msgs) with the system cmake against the ROS 2 wheels and
#      install it into the venv prefix          (only when msg_defs/ changed);
#   4. pip install -e . (the iann_mppi_ros package and its console scripts into .venv/bin)
#                                               (only when the packaging files changed).
#
# Each step keeps a content hash in .venv/.setup-stamps/, so a run with nothing to do takes
# well under a second and the script is safe to run any number of times. No `source` step is
# needed afterwards: the ROS wheels' start-up hook re-executes the venv's python with
# LD_LIBRARY_PATH=<venv>/lib, where the message libraries are installed, and the generated
# Python package lands in the venv's site-packages.
#
# Environment: PYTHON (interpreter for a new venv, default python3.11), VENV (default .venv).
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
PYTHON=${PYTHON:-python3.11}
VENV=${VENV:-$ROOT/.venv}
case "$VENV" in /*) ;; *) VENV=$ROOT/$VENV ;; esac
BUILD_DIR=$ROOT/build/msg_defs
STAMPS=$VENV/.setup-stamps

log() { echo "[setup] $*"; }
die() { echo "[setup] ERROR: $*" >&2; exit 1; }
# Hash of the named files' paths and contents (directories are walked, sorted).
tree_hash() { find "$@" -type f -print0 | LC_ALL=C sort -z | xargs -0 sha256sum | sha256sum | cut -c1-64; }
stamp_is() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp_set() { mkdir -p "$STAMPS" && echo "$2" > "$STAMPS/$1"; }

# Serialize concurrent runs in one checkout (e.g. `make -j test demo`).
mkdir -p "$ROOT/build"
exec 9> "$ROOT/build/.setup.lock"
flock 9

# --- 1. virtual environment ------------------------------------------------------------
if [ -x "$VENV/bin/python" ] && ! "$VENV/bin/python" -c \
    'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
  log "$VENV is not a Python 3.11 environment; recreating it"
  rm -rf "$VENV"
fi
if [ ! -x "$VENV/bin/python" ]; then
  command -v "$PYTHON" > /dev/null || die "$PYTHON not found (set PYTHON=/path/to/python3.11)"
  log "creating $VENV with $PYTHON"
  "$PYTHON" -m venv "$VENV"
fi
PY=$VENV/bin/python

# --- 2. Python requirements ------------------------------------------------------------
req_hash=$(tree_hash requirements.txt)
if ! stamp_is requirements "$req_hash"; then
  log "installing requirements.txt (a few minutes on a fresh venv)"
  "$PY" -m pip install --disable-pip-version-check -q -r requirements.txt
  stamp_set requirements "$req_hash"
fi

# --- 3. interface package iann_mppi_msgs -----------------------------------------------
SITE=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
MSG_ARTIFACTS=(
  "$VENV/lib/libiann_mppi_msgs__rosidl_generator_c.so"
  "$VENV/lib/libiann_mppi_msgs__rosidl_generator_py.so"
  "$VENV/lib/libiann_mppi_msgs__rosidl_typesupport_c.so"
  "$VENV/lib/libiann_mppi_msgs__rosidl_typesupport_fastrtps_c.so"
  "$VENV/lib/libiann_mppi_msgs__rosidl_typesupport_introspection_c.so"
  "$VENV/share/ament_index/resource_index/packages/iann_mppi_msgs"
)
msgs_installed() {
  local f
  for f in "${MSG_ARTIFACTS[@]}"; do [ -e "$f" ] || return 1; done
  "$PY" - <<'EOF' 2>/dev/null
import importlib.util, sys
sys.exit(importlib.util.find_spec("iann_mppi_msgs") is None)
EOF
}
# The build also depends on the generator wheels (requirements).
msg_hash=$(tree_hash msg_defs requirements.txt scripts/setup.sh)
if ! stamp_is msg_defs "$msg_hash" || ! msgs_installed; then
  command -v cmake > /dev/null || die "cmake not found (apt-get install cmake g++)"
  log "building msg_defs (iann_mppi_msgs) into $VENV"
  # Remove what a previous build installed, so deleted interfaces do not linger.
  if [ -f "$STAMPS/msg_defs.manifest" ]; then
    tr '\n' '\0' < "$STAMPS/msg_defs.manifest" | xargs -0 rm -f
  fi
  rm -rf "$BUILD_DIR"
  generator=()
  command -v ninja > /dev/null && generator=(-G Ninja)
  # PATH first finds the venv's python for any generator script that looks one up itself.
  # msg_defs/CMakeLists.txt itself copes with the wheels' exported targets (see
  # msg_defs/cmake/drop_missing_include_dirs.cmake), so configure exits 0 and any configure,
  # build or install error here aborts the script.
  PATH="$VENV/bin:$PATH" cmake -S msg_defs -B "$BUILD_DIR" "${generator[@]}" \
    -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_PREFIX_PATH="$VENV" \
    -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DPython3_EXECUTABLE="$PY" \
    -DPYTHON_EXECUTABLE="$PY" \
    -DBUILD_TESTING=OFF \
    > "$BUILD_DIR.configure.log" 2>&1 \
    || { tail -n 40 "$BUILD_DIR.configure.log" >&2; die "cmake configure failed (log: $BUILD_DIR.configure.log)"; }
  PATH="$VENV/bin:$PATH" cmake --build "$BUILD_DIR" --parallel "$(nproc)" \
    > "$BUILD_DIR.build.log" 2>&1 \
    || { tail -n 40 "$BUILD_DIR.build.log" >&2; die "msg_defs build failed (log: $BUILD_DIR.build.log)"; }
  cmake --install "$BUILD_DIR" > "$BUILD_DIR.install.log" 2>&1 \
    || { tail -n 40 "$BUILD_DIR.install.log" >&2; die "msg_defs install failed"; }
  cp "$BUILD_DIR/install_manifest.txt" "$STAMPS/msg_defs.manifest"
  # ament installs Python packages to <prefix>/lib/pythonX.Y/site-packages, which is the
  # venv's own site-packages; if some interpreter layout differs, point a .pth file there.
  pkg_init=$(grep -m1 '/iann_mppi_msgs/__init__.py$' "$BUILD_DIR/install_manifest.txt" || true)
  [ -n "$pkg_init" ] || die "msg_defs install did not produce the iann_mppi_msgs Python package"
  pkg_parent=$(dirname "$(dirname "$pkg_init")")
  if [ "$(cd "$pkg_parent" && pwd -P)" != "$(cd "$SITE" && pwd -P)" ]; then
    echo "$pkg_parent" > "$SITE/iann_mppi_msgs_prefix.pth"
  fi
  msgs_installed || die "msg_defs installed, but artifacts are missing: ${MSG_ARTIFACTS[*]}"
  # Load the C type support for real: serializing needs the generated .so files.
  "$PY" -c 'from rclpy.serialization import serialize_message
from iann_mppi_msgs.msg import TrafficState
from iann_mppi_msgs.srv import PredictBatch
serialize_message(TrafficState()); serialize_message(PredictBatch.Request())' \
    || die "iann_mppi_msgs was installed but cannot be used from $PY"
  stamp_set msg_defs "$msg_hash"
fi

# --- 4. the project itself (editable) --------------------------------------------------
# Editable installs map top-level packages when installed, so new ones (e.g. sim_node/)
# need a reinstall: hash their names along with the packaging files.
top_pkgs=$(find . -mindepth 2 -maxdepth 2 -name __init__.py -not -path './.venv/*' \
  -not -path './build/*' -not -path './test/*' | LC_ALL=C sort)
proj_hash=$( (tree_hash setup.py setup.cfg package.xml; echo "$top_pkgs") | sha256sum | cut -c1-64)
if ! stamp_is project "$proj_hash" || [ ! -x "$VENV/bin/iann-mppi" ] \
    || ! compgen -G "$SITE/iann_mppi_ros-*.dist-info" > /dev/null; then
  log "installing iann_mppi_ros (editable) into $VENV"
  "$PY" -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e .
  [ -x "$VENV/bin/iann-mppi" ] || die "pip did not install the iann-mppi console script"
  stamp_set project "$proj_hash"
fi
log "ready: $VENV"
