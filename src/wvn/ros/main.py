"""Entry point of ``wvn-ros2`` and ``python -m wvn.ros``."""

from __future__ import annotations

import argparse
import sys

__all__ = ["main", "parser"]

_DESCRIPTION = """\
Online traversability learning on a ROS 2 robot: runs wvn.WVNPipeline on the camera images,
odometry and commands, and publishes the traversability, confidence and mask images, the score,
the graphs, the footprints, the local map and /diagnostics (docs/ROS2.md)."""

_EPILOG = """\
ROS arguments (after --ros-args; every parameter also loads from a --params-file):
  -p config:=FILE             YAML configuration (default: the built-in defaults)
  -p checkpoint_path:=FILE    file of the ~/save_checkpoint and ~/load_checkpoint services
  -p learn:=false             do not start the learning thread
  -p SECTION.KEY:=VALUE       any configuration key, e.g. graph.d_mis:=0.3 or
                              topics.image:=/camera/image_raw ('wvn config' lists them all);
                              an unknown key stops the node with exit status 2
  --params-file FILE          parameters under '<node name>: ros__parameters:'
  -r __node:=NAME, -r __ns:=NS  node name (default wvn) and namespace
  --log-level LEVEL           e.g. debug, info, warn

exit status: 0 after a shutdown (Ctrl-C), 1 an error at start (such as a damaged mission
store), 2 a bad configuration or argument.

example:
  wvn-ros2 --ros-args -p config:=/etc/wvn/robot.yaml -p checkpoint_path:=/var/wvn/model.pt"""


def parser() -> argparse.ArgumentParser:
    """The parser of the arguments before ``--ros-args`` (only ``--help``)."""
    return argparse.ArgumentParser(
        prog="wvn-ros2",
        usage="wvn-ros2 [-h] [--ros-args ROS_ARGS ...]",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def main(argv: list[str] | None = None) -> int:
    """Run the node until shutdown; returns the exit status (0 also after ``--help``; 2: bad
    configuration or an unknown argument before ``--ros-args``; 1: another error at start, such
    as a damaged mission store)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.utilities import remove_ros_args

    args = sys.argv if argv is None else argv
    try:
        parser().parse_args(remove_ros_args(args)[1:])
    except rclpy_implementation.UnknownROSArgsError as exc:
        print(f"wvn-ros2: unknown ROS arguments: {exc} (see wvn-ros2 --help)", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help printed (0) or an unknown argument (2)
        return exc.code if isinstance(exc.code, int) else 2

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from wvn.errors import ConfigError, WVNError
    from wvn.ros.node import WVNNode

    rclpy.init(args=args)
    node: WVNNode | None = None
    try:
        node = WVNNode()
        rclpy.spin(node)
    except ConfigError as exc:
        print(f"wvn-ros2: configuration error: {exc}", file=sys.stderr)
        return 2
    except WVNError as exc:
        print(f"wvn-ros2: error: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
