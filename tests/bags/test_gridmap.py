"""grid_map layout: column-major storage, circular buffer, index (0, 0) at max x / max y, ROS 1 and ROS 2."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

from safefilter.bags.errors import BrokenMessageError, MissingTopicError
from safefilter.bags.gridmap import gridmap_arrays, heightmap_from_gridmap
from safefilter.bags.msgtypes import base_typestore, shipped_definitions, typestore_for
from safefilter.bags.write import _Builder, quaternion_from_rpy
from safefilter.terrain.heightmap import HeightMap


def f(x, y):
    return 1.0 + 0.5 * x - 0.25 * y + 0.1 * x * y


def message_by_hand(ros: str, *, nx=5, ny=3, res=0.1, center=(2.0, -1.0), start=(2, 1), yaw=0.0):
    """A GridMap written with grid_map's own rules, cell by cell (not with gridmap_arrays)."""
    T = base_typestore(ros).types
    b = _Builder(base_typestore(ros), ros)
    cx, cy = center
    storage = np.zeros((nx, ny), dtype=np.float32)
    c, s = math.cos(yaw), math.sin(yaw)
    for si in range(nx):
        for sj in range(ny):
            i, j = (si - start[0]) % nx, (sj - start[1]) % ny  # unwrapped index of storage cell
            mx = nx * res / 2 - (i + 0.5) * res  # offset from the centre, map axes (index 0 at max x)
            my = ny * res / 2 - (j + 0.5) * res
            storage[si, sj] = f(cx + c * mx - s * my, cy + s * mx + c * my)
    data = np.array([storage[r, col] for col in range(ny) for r in range(nx)], dtype=np.float32)  # column-major
    dim = T["std_msgs/msg/MultiArrayDimension"]
    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[dim(label="column_index", size=ny, stride=nx * ny), dim(label="row_index", size=nx, stride=nx)],
        data_offset=0,
    )
    q = quaternion_from_rpy(0.0, 0.0, yaw)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=cx, y=cy, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    info = {"resolution": res, "length_x": nx * res, "length_y": ny * res, "pose": pose}
    body = {
        "layers": ["occupancy", "elevation"],
        "basic_layers": [],
        "data": [
            T["std_msgs/msg/Float32MultiArray"](layout=layout, data=np.zeros_like(data)),
            T["std_msgs/msg/Float32MultiArray"](layout=layout, data=data),
        ],
        "outer_start_index": start[0],
        "inner_start_index": start[1],
    }
    if ros == "ros1":
        info["header"] = b.header(1.5, "odom")
    else:
        body["header"] = b.header(1.5, "odom")
    return T["grid_map_msgs/msg/GridMap"](info=T["grid_map_msgs/msg/GridMapInfo"](**info), **body)


@pytest.mark.parametrize("ros", ["ros1", "ros2"])
def test_a_hand_written_grid_map_lands_where_grid_map_puts_its_cells(ros):
    store = base_typestore(ros)
    msg = message_by_hand(ros)
    # through the bytes of the bag format, both ways
    ser, de = (
        (store.serialize_ros1, store.deserialize_ros1)
        if ros == "ros1"
        else (store.serialize_cdr, store.deserialize_cdr)
    )
    msg = de(ser(msg, "grid_map_msgs/msg/GridMap"), "grid_map_msgs/msg/GridMap")
    hm = heightmap_from_gridmap(msg, "elevation")
    assert hm.shape == (5, 3) and hm.resolution == pytest.approx(0.1)
    # cell [0, 0] is the min-x / min-y corner: centre − length/2 + res/2
    assert hm.origin == pytest.approx((2.0 - 0.25 + 0.05, -1.0 - 0.15 + 0.05))
    X = hm.origin[0] + np.arange(5)[:, None] * 0.1
    Y = hm.origin[1] + np.arange(3)[None, :] * 0.1
    np.testing.assert_allclose(hm.heights, f(X, Y).astype(np.float32), atol=0)


def test_a_map_turned_about_z_is_resampled_on_the_frame_axes():
    msg = message_by_hand("ros1", nx=20, ny=12, res=0.05, start=(3, 7), yaw=math.pi / 2)
    hm = heightmap_from_gridmap(msg, "elevation")
    # f is bilinear, so the resampled map holds it exactly where no edge or unknown cell is involved
    xs, ys = np.meshgrid(np.linspace(1.85, 2.15, 5), np.linspace(-1.35, -0.65, 5), indexing="ij")
    np.testing.assert_allclose(hm.height_at(xs, ys), f(xs, ys), atol=1e-5)
    assert hm.extent[1] - hm.extent[0] == pytest.approx(0.55)  # the map's 12 × 0.05 m now spans x


def test_missing_layer_and_tilted_or_impossible_maps_are_named():
    msg = message_by_hand("ros2")
    with pytest.raises(MissingTopicError, match=r"no layer 'height'.*\['occupancy', 'elevation'\]"):
        heightmap_from_gridmap(msg, "height", where="topic '/map'")
    q = quaternion_from_rpy(0.2, 0.0, 0.0)
    msg.info.pose.orientation.x, msg.info.pose.orientation.w = q[0], q[3]
    with pytest.raises(BrokenMessageError, match="tilted"):
        heightmap_from_gridmap(msg, "elevation")
    msg = message_by_hand("ros2")
    msg.info.length_x = 0.47  # not a whole number of 0.1 m cells
    with pytest.raises(BrokenMessageError, match="length_x"):
        heightmap_from_gridmap(msg, "elevation")


@pytest.mark.parametrize("start", [(0, 0), (3, 9), (16, 1)])
def test_heightmap_round_trip_is_exact_with_unknown_cells(start):
    rng = np.random.default_rng(1)
    h = rng.normal(0.0, 0.1, (17, 11)).astype(np.float32).astype(np.float64)
    h[rng.random(h.shape) < 0.2] = np.nan
    hm = HeightMap(h, 0.008, (0.123, -4.56))
    b = _Builder(base_typestore("ros2"), "ros2")
    msg = b.grid_map(0.0, hm, "odom", start)
    assert (msg.outer_start_index, msg.inner_start_index) == start
    back = heightmap_from_gridmap(msg, "elevation")
    np.testing.assert_array_equal(back.heights, hm.heights)  # NaN in the same cells, float32 values kept
    assert back.origin == pytest.approx(hm.origin, abs=1e-15)
    data, geo, size = gridmap_arrays(hm, start=start)
    assert size == (17, 11) and geo.length_x == pytest.approx(17 * 0.008) and data.dtype == np.float32


def test_shipped_definitions_are_registered_on_a_local_typestore_only():
    from rosbags.typesys import Stores, get_typestore

    for ros in ("ros1", "ros2"):
        assert set(shipped_definitions(ros)) == {"grid_map_msgs/msg/GridMap", "grid_map_msgs/msg/GridMapInfo"}
    ros1 = base_typestore("ros1").fielddefs["grid_map_msgs/msg/GridMap"][1]
    ros2 = base_typestore("ros2").fielddefs["grid_map_msgs/msg/GridMap"][1]
    assert ros1[0][0] == "info" and ros2[0][0] == "header"  # the two layouts
    assert "header" in [f[0] for f in base_typestore("ros1").fielddefs["grid_map_msgs/msg/GridMapInfo"][1]]
    assert "header" not in [f[0] for f in base_typestore("ros2").fielddefs["grid_map_msgs/msg/GridMapInfo"][1]]
    typestore_for("ros1", [])
    assert "grid_map_msgs/msg/GridMap" not in get_typestore(Stores.ROS1_NOETIC).fielddefs
