"""Entry point of ``wvn-ros2`` and ``python -m wvn.ros``."""

from __future__ import annotations

import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the node until shutdown; returns the exit status (2: bad configuration, 1: another
    error at start, such as a damaged mission store)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from wvn.errors import ConfigError, WVNError
    from wvn.ros.node import WVNNode

    rclpy.init(args=sys.argv if argv is None else argv)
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
