"""LocalMap: elevation and traversability fusion of a known plane and box, motion, averaging."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wvn.config import MapConfig, load_config_dict
from wvn.errors import ConfigError, InputError
from wvn.mapping import LocalMap

H, W = 120, 160
K = np.array([[150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]])
BOX = (np.array([2.03, -0.27, 0.0]), np.array([2.47, 0.27, 0.5]))
"""Box on the ground, faces off the 0.1 m grid: cells x 2.1-2.4, y -0.2-0.2 lie wholly inside."""
BOX_TRAV, GROUND_TRAV = 0.2, 0.9


def camera_pose(pitch_deg: float = 30.0, height: float = 1.0) -> np.ndarray:
    """Optical frame at (0, 0, height) looking along world +x, pitched down."""
    a = math.radians(pitch_deg)
    z = np.array([math.cos(a), 0.0, -math.sin(a)])
    x = np.array([0.0, -1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = [0.0, 0.0, height]
    return T


def render(T: np.ndarray, box: bool) -> tuple[np.ndarray, np.ndarray]:
    """Exact z-depth of the plane z = 0 (and the box), and a traversability image of them."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = d_cam @ T[:3, :3].T  # world direction per unit z-depth
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
        t_box = np.full((H, W), np.inf)
        if box:
            lo, hi = BOX
            t1, t2 = (lo - o) / d, (hi - o) / d
            near = np.nanmax(np.minimum(t1, t2), axis=-1)
            far = np.nanmin(np.maximum(t1, t2), axis=-1)
            t_box = np.where((near <= far) & (near > 0), near, np.inf)
    depth = np.minimum(t_plane, t_box)
    trav = np.where(t_box < t_plane, BOX_TRAV, GROUND_TRAV)
    return np.where(np.isfinite(depth), depth, np.nan), trav


def cells(m: LocalMap, layer: str, x: tuple[float, float], y: tuple[float, float]) -> np.ndarray:
    xs, ys = m.cell_centers()
    sel = (xs[:, None] > x[0]) & (xs[:, None] < x[1]) & (ys[None, :] > y[0]) & (ys[None, :] < y[1])
    return m.layers[layer][sel]


def test_plane_lands_in_front_of_the_camera_at_zero_height() -> None:
    m = LocalMap(MapConfig(ray_stride=1))
    depth, trav = render(camera_pose(), box=False)
    assert m.fuse_depth(depth, K, camera_pose(), trav) > 100
    seen = np.isfinite(m.layers["elevation"])
    assert np.abs(m.layers["elevation"][seen]).max() < 1e-9
    xs, _ = m.cell_centers()
    assert not seen[xs < 0.5].any()  # behind and below the camera: never seen, unknown
    assert np.array_equal(seen, np.isfinite(m.layers["traversability"]))
    assert np.allclose(m.layers["traversability"][seen], GROUND_TRAV)
    near = cells(m, "variance", (1.5, 1.7), (-0.1, 0.1))
    far = cells(m, "variance", (2.5, 2.7), (-0.1, 0.1))
    assert (
        np.isfinite(near).all() and np.isfinite(far).all() and far.min() > near.max()
    )  # variance grows with range


def test_box_elevation_traversability_and_its_shadow() -> None:
    T = camera_pose()
    depth, trav = render(T, box=True)
    m = LocalMap(MapConfig(ray_stride=1))
    m.fuse_depth(depth, K, T, trav)
    top = cells(m, "elevation", (2.1, 2.4), (-0.2, 0.2))
    assert top.size == 12 and np.allclose(top, 0.5)
    assert np.allclose(cells(m, "traversability", (2.1, 2.4), (-0.2, 0.2)), BOX_TRAV)
    assert np.allclose(cells(m, "elevation", (1.0, 1.9), (-0.2, 0.2)), 0.0)
    assert np.allclose(cells(m, "traversability", (1.0, 1.9), (-0.2, 0.2)), GROUND_TRAV)
    # the box hides the ground behind it up to x = 2.47 * 1 / 0.5 ~ 4.9 m: unknown in both layers
    for layer in ("elevation", "traversability"):
        assert np.isnan(cells(m, layer, (2.5, 3.9), (-0.15, 0.15))).all()


def test_a_coarser_traversability_image_is_resampled_to_the_depth_pixels() -> None:
    T = camera_pose()
    depth, trav = render(T, box=True)
    m = LocalMap(MapConfig(ray_stride=2))
    m.fuse_depth(depth, K, T, trav[::2, ::2])  # the prediction at half the depth's resolution
    assert np.allclose(cells(m, "traversability", (2.1, 2.4), (-0.2, 0.2)), BOX_TRAV)
    assert np.allclose(cells(m, "traversability", (1.0, 1.9), (-0.2, 0.2)), GROUND_TRAV)


def test_a_confidence_image_is_fused_into_its_own_layer_and_moves_with_the_map() -> None:
    T = camera_pose()
    depth, trav = render(T, box=True)
    confidence = np.where(trav == BOX_TRAV, 0.1, 0.8)  # the box novel, the ground familiar
    m = LocalMap(MapConfig(ray_stride=1))
    assert "confidence" not in m.layers
    m.fuse_depth(depth, K, T, trav, confidence=confidence)
    assert np.allclose(cells(m, "confidence", (2.1, 2.4), (-0.2, 0.2)), 0.1)
    assert np.allclose(cells(m, "confidence", (1.0, 1.9), (-0.2, 0.2)), 0.8)
    seen = np.isfinite(m.layers["traversability"])
    assert np.array_equal(np.isfinite(m.layers["confidence"]), seen)  # the same points
    m.move_to((1.0, 0.0))
    assert np.allclose(cells(m, "confidence", (2.1, 2.4), (-0.2, 0.2)), 0.1)
    before = {k: v.copy() for k, v in m.layers.items()}
    with pytest.raises(InputError, match="confidence must be a non-empty"):
        m.fuse_depth(depth, K, T, 1.0 - trav, confidence=np.zeros(5))
    for k, v in before.items():  # the bad call fused nothing, not even its good image
        assert np.array_equal(m.layers[k], v, equal_nan=True)
    with pytest.raises(InputError, match="image layer"):
        m.fuse_traversability_points(np.zeros((1, 3)), [0.5], "elevation")
    assert np.allclose(cells(m, "elevation", (2.1, 2.4), (-0.2, 0.2)), 0.5)  # nothing lost


def test_raycast_through_the_elevation_without_depth_matches_the_depth_points() -> None:
    T = camera_pose()
    depth, trav = render(T, box=True)
    m = LocalMap(MapConfig(ray_stride=1))
    m.fuse_depth(depth, K, T)  # elevation only
    assert np.isnan(m.layers["traversability"]).all()
    m.fuse_traversability(trav, K, T)  # no depth: rays marched through the elevation
    assert np.allclose(cells(m, "traversability", (2.1, 2.4), (-0.2, 0.2)), BOX_TRAV)
    assert np.allclose(cells(m, "traversability", (1.0, 1.9), (-0.2, 0.2)), GROUND_TRAV)
    assert np.isnan(cells(m, "traversability", (2.6, 3.9), (-0.15, 0.15))).all()  # occluded


def test_moving_keeps_cells_in_the_world_frame() -> None:
    m = LocalMap(MapConfig(size=4.0, resolution=0.1))
    p = np.array([[1.05, -0.55, 0.3]])
    m.fuse_points(p)
    m.fuse_traversability_points(p, [0.4])
    before = m.origin_index.copy()
    m.move_to((0.73, 0.41))
    assert np.array_equal(m.origin_index - before, [7, 4])  # whole cells
    idx, inside = m.world_to_index(p[:, :2])
    assert inside.all()
    assert m.layers["elevation"][idx[0, 0], idx[0, 1]] == 0.3
    assert m.layers["traversability"][idx[0, 0], idx[0, 1]] == 0.4
    assert np.isfinite(m.layers["elevation"]).sum() == 1
    assert np.allclose(m.center, (0.75, 0.45))
    m.move_to((100.0, 100.0))
    m.move_to((0.73, 0.41))
    assert np.isnan(m.layers["elevation"]).all()  # left the map: forgotten, unknown again


def test_exponential_averaging_of_traversability() -> None:
    m = LocalMap(MapConfig(traversability_alpha=0.5))
    p = np.array([[0.52, 0.52, 0.0], [0.58, 0.57, 0.0]])  # one cell
    assert m.fuse_traversability_points(p, [0.2, 0.6]) == 1  # a scan's mean: 0.4
    idx, _ = m.world_to_index(p[:1, :2])
    cell = (idx[0, 0], idx[0, 1])
    assert m.layers["traversability"][cell] == pytest.approx(0.4)
    m.fuse_traversability_points(p[:1], [1.0])
    assert m.layers["traversability"][cell] == pytest.approx(0.7)
    m.fuse_traversability_points(p[:1], [0.0])
    assert m.layers["traversability"][cell] == pytest.approx(0.35)
    assert np.isfinite(m.layers["traversability"]).sum() == 1  # every other cell unknown
    latest = LocalMap(MapConfig(traversability_alpha=1.0))
    latest.fuse_traversability_points(p[:1], [0.9])
    latest.fuse_traversability_points(p[:1], [0.1])
    assert latest.layers["traversability"][cell] == pytest.approx(0.1)


def test_kalman_and_max_elevation_fusion() -> None:
    cfg = MapConfig(point_variance=0.01, mahalanobis_threshold=3.0)
    m = LocalMap(cfg)
    idx, _ = m.world_to_index([[0.55, 0.55]])
    cell = (idx[0, 0], idx[0, 1])
    # per scan the highest point of a cell counts
    m.fuse_points([[0.55, 0.55, 0.0], [0.52, 0.58, -0.2]])
    assert m.layers["elevation"][cell] == 0.0 and m.layers["variance"][cell] == 0.01
    m.fuse_points([[0.55, 0.55, 0.1]])
    assert m.layers["elevation"][cell] == pytest.approx(0.05)
    assert m.layers["variance"][cell] == pytest.approx(0.005)
    m.fuse_points([[0.55, 0.55, 1.0]])  # 0.95 m above, >> 3 sigma: replaces
    assert m.layers["elevation"][cell] == 1.0 and m.layers["variance"][cell] == 0.01
    mx = LocalMap(MapConfig(elevation_fusion="max"))
    mx.fuse_points([[0.55, 0.55, 0.3]])
    mx.fuse_points([[0.55, 0.55, 0.1]])
    assert mx.layers["elevation"][cell] == 0.3


def test_update_rate_and_errors() -> None:
    m = LocalMap(MapConfig(update_rate=5.0))
    assert m.due(0.0) and not m.due(0.1) and m.due(0.2)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        m.fuse_points(np.zeros((4, 2)))
    with pytest.raises(InputError, match="values"):
        m.fuse_traversability_points(np.zeros((4, 3)), [0.5])
    with pytest.raises(InputError, match="depth must have"):
        m.fuse_traversability(np.zeros((10, 10)), K, camera_pose(), depth=np.ones((5, 5)))
    with pytest.raises(ConfigError, match=r"map\.traversability_alpha"):
        load_config_dict({"map": {"traversability_alpha": 0.0}})
    with pytest.raises(ConfigError, match=r"map\.resolution"):
        MapConfig(resolution=-0.1)
