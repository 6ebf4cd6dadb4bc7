"""Static transforms to camera extrinsics (wvn.ros.extrinsics), without a running node."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("geometry_msgs.msg", reason="ROS 2 wheels absent: pip install -e '.[ros]'")

from geometry_msgs.msg import TransformStamped
from scipy.spatial.transform import Rotation

from wvn.errors import InputError
from wvn.ros.extrinsics import (
    MAX_FRAMES,
    QUATERNION_TOLERANCE,
    StaticTransform,
    TransformTree,
    transform_from_msg,
)


def pose(rotvec: tuple[float, float, float], xyz: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = xyz
    return T


def msg(parent: str, child: str, T: np.ndarray, q_scale: float = 1.0) -> TransformStamped:
    m = TransformStamped(child_frame_id=child)
    m.header.frame_id = parent
    tr, q = m.transform.translation, m.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in T[:3, 3])
    q.x, q.y, q.z, q.w = (float(v) * q_scale for v in Rotation.from_matrix(T[:3, :3]).as_quat())
    return m


A = pose((0.1, -0.2, 0.3), (0.2, 0.0, 0.5))
B = pose((-1.2, 0.4, 0.1), (0.05, -0.1, 0.2))


def test_a_message_gives_the_parent_child_pose() -> None:
    tf = transform_from_msg(msg("base", "mast", A))
    assert (tf.parent, tf.child) == ("base", "mast")
    np.testing.assert_allclose(tf.T, A, atol=1e-12)
    near = transform_from_msg(msg("base", "mast", A, q_scale=1.0 + QUATERNION_TOLERANCE / 2))
    np.testing.assert_allclose(near.T, A, atol=1e-12)  # normalised within the tolerance


@pytest.mark.faults
@pytest.mark.parametrize(
    ("parent", "child", "q_scale", "nan", "match"),
    [
        pytest.param("", "mast", 1.0, False, "two different frame ids", id="no-parent"),
        pytest.param("mast", "mast", 1.0, False, "two different frame ids", id="own-parent"),
        pytest.param(
            "base", "mast", 1.01, False, r"quaternion has norm 1\.01, expected 1", id="q-norm"
        ),
        pytest.param("base", "mast", 0.0, False, "quaternion has norm 0", id="q-zero"),
        pytest.param("base", "mast", 1.0, True, "NaN or infinite", id="inf"),
    ],
)
def test_a_bad_message_is_refused(
    parent: str, child: str, q_scale: float, nan: bool, match: str
) -> None:
    m = msg(parent, child, A, q_scale)
    if nan:
        m.transform.translation.z = float("inf")
    with pytest.raises(InputError, match=match):
        transform_from_msg(m)


def test_the_chain_from_the_root_is_composed() -> None:
    tree = TransformTree("base")
    tree.add(StaticTransform("mast", "camera", B))
    assert tree.lookup("camera") is None  # mast not yet placed
    tree.add(StaticTransform("base", "mast", A))
    T = tree.lookup("camera")
    assert T is not None
    np.testing.assert_allclose(T, A @ B, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("base"), np.eye(4))
    tree.add(StaticTransform("base", "mast", B))  # the newest transform of a frame counts
    np.testing.assert_allclose(tree.lookup("camera"), B @ B, atol=1e-12)


@pytest.mark.faults
def test_loops_and_a_parent_of_the_root_are_refused() -> None:
    tree = TransformTree("base")
    tree.add(StaticTransform("base", "mast", A))
    tree.add(StaticTransform("mast", "camera", B))
    with pytest.raises(InputError, match="base is the root frame"):
        tree.add(StaticTransform("camera", "base", A))
    with pytest.raises(InputError, match="closes a loop: camera lies below mast"):
        tree.add(StaticTransform("camera", "mast", A))
    np.testing.assert_allclose(tree.lookup("camera"), A @ B, atol=1e-12)  # unchanged
    assert len(tree) == 2


@pytest.mark.faults
def test_the_tree_is_bounded() -> None:
    tree = TransformTree("base")
    for k in range(MAX_FRAMES):
        tree.add(StaticTransform("base", f"f{k}", A))
    tree.add(StaticTransform("base", "f0", B))  # replacing a frame still works
    with pytest.raises(InputError, match=f"more than {MAX_FRAMES} frames"):
        tree.add(StaticTransform("base", "one_more", A))
