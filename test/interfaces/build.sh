#!/usr/bin/env bash
# Build the test-only interface packages (test/interfaces/*: nav2_msgs with ComputePathToPose)
# into a git-ignored test workspace, never into the product's install/.
#
#   test/interfaces/build.sh [WORKSPACE]     (default: test_ws; run from anywhere)
#   source test_ws/install/setup.bash        (after install/setup.bash) to use them
#
# Needs the venv from requirements.txt (ament_cmake, rosidl_default_generators from PyPI) and
# cmake, gcc, g++ (Debian). Recipe and pitfalls: ROS 2 from PyPI wheels, see docs/nav2.md.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
ws="${1:-$root/test_ws}"
venv="${VENV:-$root/.venv}"
py="$venv/bin/python"
for tool in cmake gcc g++; do
  command -v "$tool" >/dev/null || { echo "build.sh: $tool not found (apt-get install cmake g++)" >&2; exit 1; }
done
# The wheels' CMake targets name the include dirs of the machine that built them
# (/opt/python/cp311-cp311/...); point those at this interpreter's and numpy's include dirs.
read -r py_inc np_inc < <("$py" -c "import sysconfig, numpy; print(sysconfig.get_paths()['include'], numpy.get_include())")
want_py=/opt/python/cp311-cp311/include/python3.11
want_np=/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include
for pair in "$want_py:$py_inc" "$want_np:$np_inc"; do
  link="${pair%%:*}"; target="${pair#*:}"
  if [ ! -e "$link" ]; then
    mkdir -p "$(dirname "$link")"
    ln -sfn "$target" "$link"
  fi
done
prefix="$("$py" -c 'import sys; print(sys.prefix)')"
export AMENT_PREFIX_PATH="$prefix" CMAKE_PREFIX_PATH="$prefix" PATH="$venv/bin:$PATH" VIRTUAL_ENV="$venv"
unset PYTHONPATH COLCON_PREFIX_PATH
mkdir -p "$ws"
ws="$(cd "$ws" && pwd)"  # absolute: colcon runs from inside it
cd "$ws"
"$venv/bin/colcon" build --paths "$here"/*/ --build-base "$ws/build" --install-base "$ws/install" \
  --merge-install --cmake-args -DPython3_EXECUTABLE="$py" -DBUILD_TESTING=OFF \
  > "$ws/build.log" 2>&1 || { tail -40 "$ws/build.log" >&2; echo "build.sh: failed, log $ws/build.log" >&2; exit 1; }
test -f "$ws/install/setup.bash"
touch "$ws/install/.stamp"
echo "build.sh: built $(cd "$here" && ls -d */ | tr -d / | tr '\n' ' ')into $ws/install"
