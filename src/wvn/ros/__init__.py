"""ROS 2 interface of wvn: the ``wvn-ros2`` node (docs/ROS2.md).

Needs the optional extra ``pip install -e '.[ros]'`` (the ROS 2 Jazzy PyPI wheels); the core
package never imports this one. Import :class:`wvn.ros.node.WVNNode` or run ``wvn-ros2``.
"""
