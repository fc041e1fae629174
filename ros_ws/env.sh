# Source me (bash): the project's venv + the colcon overlay of ros_ws.
#   . ros_ws/env.sh
_xa_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$_xa_root/.venv/bin/activate"
# The PyPI wheels of ROS 2 keep their ament index in the venv: it must be on the prefix path.
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$_xa_root/.venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$_xa_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
if [ -f "$_xa_root/ros_ws/install/local_setup.bash" ]; then
  . "$_xa_root/ros_ws/install/local_setup.bash"
fi
export PATH="$_xa_root/ros_ws:$PATH"  # ros_ws/ros2run: `ros2 run` for the pip-only set-up
unset _xa_root
