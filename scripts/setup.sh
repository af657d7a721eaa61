#!/usr/bin/env bash
# Prepare the project's virtual environment (.venv); `make setup` runs this.
#
#   1. create .venv with python3.11 (recreated if it holds another Python version);
#   2. pip install -r requirements.txt          (only when requirements.txt changed);
#   3. build msg_defs/ (iann_mppi_msgs) with the system cmake against the ROS 2 wheels and
#      install it into the venv prefix          (only when msg_defs/ changed); the same for
#      vendor_msgs/ (tf2_msgs, ackermann_msgs and the Autoware messages the adapter uses),
#      only where the interpreter cannot import them already (a real install's are never
#      shadowed);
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

# --- 3. interface packages ------------------------------------------------------------
SITE=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# msgs_installed PKG: its libraries, its ament index entry and its Python package are there.
msgs_installed() {
  local pkg=$1 lib
  for lib in rosidl_generator_c rosidl_generator_py rosidl_typesupport_c \
      rosidl_typesupport_fastrtps_c rosidl_typesupport_introspection_c; do
    [ -e "$VENV/lib/lib${pkg}__${lib}.so" ] || return 1
  done
  [ -e "$VENV/share/ament_index/resource_index/packages/$pkg" ] || return 1
  "$PY" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('$pkg') is None)" \
    2>/dev/null
}
# build_msgs PKG SRC STAMP CHECK: build the rosidl package in SRC with the system cmake against
# the ROS 2 wheels, install it into the venv prefix, and run the Python CHECK (it must load
# the C type support for real: serializing needs the generated .so files).
build_msgs() {
  local pkg=$1 src=$2 stamp=$3 check=$4 build_dir=$ROOT/build/$1
  command -v cmake > /dev/null || die "cmake not found (apt-get install cmake g++)"
  log "building $src ($pkg) into $VENV"
  # Remove what a previous build installed, so deleted interfaces do not linger.
  if [ -f "$STAMPS/$stamp.manifest" ]; then
    tr '\n' '\0' < "$STAMPS/$stamp.manifest" | xargs -0 rm -f
  fi
  rm -rf "$build_dir"
  local generator=()
  command -v ninja > /dev/null && generator=(-G Ninja)
  # PATH first finds the venv's python for any generator script that looks one up itself.
  # msg_defs/cmake/drop_missing_include_dirs.cmake copes with the wheels' exported targets, so
  # configure exits 0 and any configure, build or install error here aborts the script.
  PATH="$VENV/bin:$PATH" cmake -S "$src" -B "$build_dir" "${generator[@]}" \
    -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_PREFIX_PATH="$VENV" \
    -DCMAKE_INSTALL_PREFIX="$VENV" \
    -DPython3_EXECUTABLE="$PY" \
    -DPYTHON_EXECUTABLE="$PY" \
    -DIANN_MPPI_CMAKE_DIR="$ROOT/msg_defs/cmake" \
    -DBUILD_TESTING=OFF \
    > "$build_dir.configure.log" 2>&1 \
    || { tail -n 40 "$build_dir.configure.log" >&2; die "cmake configure of $src failed (log: $build_dir.configure.log)"; }
  PATH="$VENV/bin:$PATH" cmake --build "$build_dir" --parallel "$(nproc)" \
    > "$build_dir.build.log" 2>&1 \
    || { tail -n 40 "$build_dir.build.log" >&2; die "$src build failed (log: $build_dir.build.log)"; }
  cmake --install "$build_dir" > "$build_dir.install.log" 2>&1 \
    || { tail -n 40 "$build_dir.install.log" >&2; die "$src install failed"; }
  cp "$build_dir/install_manifest.txt" "$STAMPS/$stamp.manifest"
  # ament installs Python packages to <prefix>/lib/pythonX.Y/site-packages, which is the
  # venv's own site-packages; if some interpreter layout differs, point a .pth file there.
  local pkg_init pkg_parent
  pkg_init=$(grep -m1 "/$pkg/__init__.py\$" "$build_dir/install_manifest.txt" || true)
  [ -n "$pkg_init" ] || die "$src install did not produce the $pkg Python package"
  pkg_parent=$(dirname "$(dirname "$pkg_init")")
  if [ "$(cd "$pkg_parent" && pwd -P)" != "$(cd "$SITE" && pwd -P)" ]; then
    echo "$pkg_parent" > "$SITE/${pkg}_prefix.pth"
  fi
  msgs_installed "$pkg" || die "$src installed, but some of its artifacts are missing"
  "$PY" -c "$check" || die "$pkg was installed but cannot be used from $PY"
}

# iann_mppi_msgs (msg_defs/). The build also depends on the generator wheels (requirements).
msg_hash=$(tree_hash msg_defs requirements.txt scripts/setup.sh)
if ! stamp_is msg_defs "$msg_hash" || ! msgs_installed iann_mppi_msgs; then
  build_msgs iann_mppi_msgs msg_defs msg_defs 'from rclpy.serialization import serialize_message
from iann_mppi_msgs.msg import TrafficState
from iann_mppi_msgs.srv import PredictBatch
serialize_message(TrafficState()); serialize_message(PredictBatch.Request())'
  stamp_set msg_defs "$msg_hash"
fi

# Standard interfaces without PyPI wheels (vendor_msgs/README.md): built only where the
# interpreter cannot import them already, so a real ROS install's (a sourced /opt/ros/jazzy)
# are used as they are and never shadowed. Once built here, they are kept up to date.
for vendor in tf2_msgs:TFMessage ackermann_msgs:AckermannDriveStamped \
    autoware_perception_msgs:TrackedObjects autoware_control_msgs:Control \
    autoware_planning_msgs:Trajectory; do
  pkg=${vendor%%:*}
  msg=${vendor##*:}
  vendor_hash=$(tree_hash "vendor_msgs/$pkg" requirements.txt scripts/setup.sh)
  if [ -f "$STAMPS/vendor_$pkg" ]; then
    # Ours: rebuild when the definitions (or the generators) changed or a file went missing.
    stamp_is "vendor_$pkg" "$vendor_hash" && msgs_installed "$pkg" && continue
  elif "$PY" -c "import $pkg.msg" 2>/dev/null; then
    log "$pkg: using the installed one ($("$PY" -c "import $pkg; print($pkg.__path__[0])"))"
    continue
  fi
  build_msgs "$pkg" "vendor_msgs/$pkg" "vendor_$pkg" "from rclpy.serialization import serialize_message
from $pkg.msg import $msg
serialize_message($msg())"
  stamp_set "vendor_$pkg" "$vendor_hash"
done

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
