"""ROS map_server format: hand-written PGM/PNG + YAML files load with map_server's semantics, saved
files re-load identically and look like map_saver's, and malformed or inconsistent files are refused."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from robot.geometry import Pose2D
from robot.grid import OccupancyGrid
from robot.mapfile import (
    MapBundle,
    MapFileError,
    MapMeta,
    Zone,
    decode_image_table,
    load_map,
    load_map_bytes,
    save_map,
    side_file_path,
)

# A 4 x 3 image written by hand: top row first, as in the file.
#   row 0 (top, highest y):  0   205 254 100
#   row 1:                  254 254  0   230
#   row 2 (bottom, y=origin): 0   0  254 254
PIXELS = [[0, 205, 254, 100], [254, 254, 0, 230], [0, 0, 254, 254]]
P5 = b"P5\n# CREATOR: hand\n4 3\n255\n" + bytes(v for row in PIXELS for v in row)
P2 = b"P2\n4 3\n255\n" + b"\n".join(b" ".join(str(v).encode() for v in row) for row in PIXELS) + b"\n"

YAML = """image: hand.pgm
resolution: 0.5
origin: [-1.0, 2.0, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
"""


def _png(arr: np.ndarray, mode: str) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr.astype(np.uint8), mode=mode).save(buf, format="PNG")
    return buf.getvalue()


def test_trinary_p5_decodes_like_map_server_and_flips_rows():
    b = load_map_bytes(YAML, P5)
    # Bottom image row becomes grid row 0. 100 -> p=0.61 unknown; 230 -> p=0.098 free.
    expected = np.array([[100, 100, 0, 0], [0, 0, 100, 0], [100, -1, 0, -1]], dtype=np.int8)
    np.testing.assert_array_equal(b.grid.data, expected)
    assert b.grid.resolution == 0.5
    assert b.grid.origin == Pose2D(-1.0, 2.0, 0.0)
    # Cell (col 2, row 1) is occupied; its centre in the map frame is (-1 + 2.5*0.5, 2 + 1.5*0.5).
    assert b.grid.value_at(0.25, 2.75) == 100
    assert b.grid.value_at(-0.75, 2.25) == 100 and b.grid.value_at(0.25, 2.25) == 0
    assert b.meta.mode == "trinary" and not b.meta.negate


def test_ascii_p2_equals_binary_p5():
    np.testing.assert_array_equal(load_map_bytes(YAML, P2).grid.data, load_map_bytes(YAML, P5).grid.data)


def test_negate_inverts_the_image():
    b = load_map_bytes(YAML.replace("negate: 0", "negate: 1"), P5)
    # negate: value' = 255 - value; 0 -> 255 (free), 254 -> 1 (occupied), 205 -> 50 (p=0.80, occupied)
    # 100 -> 155 (p=0.39 unknown), 230 -> 25 (p=0.90 occupied).
    expected = np.array([[0, 0, 100, 100], [100, 100, 0, 100], [0, 100, 100, -1]], dtype=np.int8)
    np.testing.assert_array_equal(b.grid.data, expected)
    assert b.meta.negate


def test_rotated_origin_places_cells_by_yaw():
    text = YAML.replace("origin: [-1.0, 2.0, 0.0]", "origin: [1.0, 1.0, 1.5707963267948966]")
    b = load_map_bytes(text, P5)
    assert b.grid.origin.yaw == pytest.approx(math.pi / 2)
    # With yaw 90 deg the grid's +x (columns) runs along map +y, its +y (rows) along map -x.
    # Cell (col 2, row 1) centre in grid frame (1.25, 0.75) -> map (1 - 0.75, 1 + 1.25).
    x, y = b.grid.cell_to_world(2, 1)
    assert (float(x), float(y)) == pytest.approx((0.25, 2.25))
    assert b.grid.value_at(0.25, 2.25) == 100
    assert b.grid.value_at(0.75, 1.25) == 100  # cell (0, 0): bottom-left pixel, black
    assert b.grid.value_at(1.25, 1.25) == -1  # outside (x beyond origin in -x direction only)


def test_scale_mode_keeps_intermediate_values_and_alpha_unknown():
    text = YAML + "mode: scale\n"
    b = load_map_bytes(text, P5)
    # 100: p = 155/255 = 0.6078; ratio = (p - 0.196)/(0.65 - 0.196); value = int(1 + 98*ratio)
    p = 155 / 255
    expect = int(1 + 98 * (p - 0.196) / (0.65 - 0.196))
    assert b.grid.data[2, 3] == expect and 1 <= expect <= 99
    # 205: p = 50/255 = 0.19608, just above free_thresh: ratio 0.0002 -> int(1.02) = 1.
    assert b.grid.data[2, 1] == 1
    # An RGBA pixel with alpha 0 is unknown in scale mode, but alpha is ignored in trinary mode.
    rgba = np.zeros((1, 2, 4), dtype=np.uint8)
    rgba[0, 0] = (120, 120, 120, 0)
    rgba[0, 1] = (120, 120, 120, 255)
    png = _png(rgba, "RGBA")
    sb = load_map_bytes(text.replace("hand.pgm", "a.png"), png)
    assert sb.grid.data[0, 0] == -1 and 1 <= sb.grid.data[0, 1] <= 99
    tb = load_map_bytes(YAML.replace("hand.pgm", "a.png"), png)
    assert tb.grid.data[0, 0] == tb.grid.data[0, 1] == -1


def test_colour_png_uses_the_channel_mean():
    rgb = np.array([[[255, 255, 0], [0, 0, 30]]], dtype=np.uint8)  # means 170 and 10
    b = load_map_bytes(YAML.replace("hand.pgm", "c.png"), _png(rgb, "RGB"))
    # 170 -> p = 0.333: unknown; 10 -> p = 0.96: occupied.
    np.testing.assert_array_equal(b.grid.data, [[-1, 100]])


def test_raw_mode_stores_values():
    img = np.array([[0, 55, 100, 255]], dtype=np.uint8)
    b = load_map_bytes(YAML.replace("hand.pgm", "r.png") + "mode: raw\n", _png(img, "L"))
    np.testing.assert_array_equal(b.grid.data, [[0, 55, 100, -1]])
    with pytest.raises(MapFileError, match="raw mode"):
        load_map_bytes(YAML.replace("hand.pgm", "r.png") + "mode: raw\n", _png(np.array([[150]]), "L"))


def test_save_writes_map_saver_files_and_round_trips(tmp_path):
    data = np.array([[0, 0, 100, -1], [100, 10, 80, 0]], dtype=np.int8)
    grid = OccupancyGrid(data, 0.05, Pose2D(-3.0, 4.5, 0.3))
    bundle = MapBundle(grid, {"start": Pose2D(-2.95, 4.6, 0.5), "dock": Pose2D(-2.9, 4.55, -1.0)},
                       [Zone("keepout", np.array([[-3, 4.5], [-2.9, 4.5], [-2.9, 4.6]]), name="k"),
                        Zone("speed", np.array([[-3, 4.5], [-2.9, 4.5], [-2.9, 4.6]]), name="s",
                             max_speed_mps=0.2)],
                       MapMeta(), "tiny")
    path = save_map(bundle, tmp_path / "tiny.yaml")
    raw = (tmp_path / "tiny.pgm").read_bytes()
    header = b"P5\n# CREATOR: forklift-station mapfile.py 0.050 m/pix\n4 2\n255\n"
    assert raw.startswith(header)
    pixels = np.frombuffer(raw[len(header):], dtype=np.uint8).reshape(2, 4)
    # Top image row = grid row 1. map_saver: 0..25 -> 254, >= 65 -> 0, else 205.
    np.testing.assert_array_equal(pixels, [[0, 254, 0, 254], [254, 254, 0, 205]])
    text = path.read_text()
    assert "image: tiny.pgm" in text and "origin: [-3.0, 4.5, 0.3]" in text and "negate: 0" in text
    assert "station" not in text  # the ROS YAML stays ROS-clean
    assert side_file_path(path).exists()
    back = load_map(path)
    np.testing.assert_array_equal(back.grid.data, np.array([[0, 0, 100, -1], [100, 0, 100, 0]]))
    assert back.grid.origin == grid.origin and back.grid.resolution == 0.05
    assert back.name == "tiny"
    assert back.stations["dock"].as_tuple() == pytest.approx((-2.9, 4.55, -1.0))
    assert [z.kind for z in back.zones] == ["keepout", "speed"] and back.zones[1].max_speed_mps == 0.2


def test_save_scale_and_negate_png_round_trip_exactly(tmp_path):
    rng = np.random.default_rng(1)
    data = rng.integers(-1, 101, size=(7, 9)).astype(np.int8)
    for meta in (MapMeta(mode="scale"), MapMeta(mode="scale", negate=True), MapMeta(negate=True)):
        grid = OccupancyGrid(data.copy(), 0.1, Pose2D(0.0, 0.0, 0.0))
        bundle = MapBundle(grid, {"start": Pose2D(0.05, 0.05, 0.0)}, [], meta, "r")
        back = load_map(save_map(bundle, tmp_path / "r.yaml", image_format="png"))
        if meta.mode == "scale":
            # Each value 1..99 maps to a pixel decoding to it, or to the nearest decodable value.
            table = decode_image_table(meta)
            assert np.all(np.abs(back.grid.data.astype(int) - data) <= 1)
            assert np.all(back.grid.data[data == 0] == 0) and np.all(back.grid.data[data == 100] == 100)
            assert np.all(back.grid.data[data == -1] == -1) and table.max() == 100
        else:
            expect = np.where(data < 0, -1, np.where(data >= 65, 100, np.where(data <= 25, 0, -1)))
            np.testing.assert_array_equal(back.grid.data, expect)
        assert back.meta.negate == meta.negate


def test_ros_map_without_side_file_gets_a_default_start(tmp_path):
    (tmp_path / "hand.pgm").write_bytes(P5)
    (tmp_path / "hand.yaml").write_text(YAML)
    b = load_map(tmp_path / "hand.yaml")
    assert b.name == "hand" and not b.meta.stations_from_file
    start = b.stations["start"]
    assert b.grid.value_at(start.x, start.y) == 0  # the free cell nearest the map origin (0, 0)
    assert (start.x, start.y) == pytest.approx((0.25, 2.25))  # bottom row, third cell


BAD_YAML = [
    (YAML.replace("resolution: 0.5\n", ""), "missing key.*resolution"),
    (YAML.replace("resolution: 0.5", "resolution: -0.05"), "resolution.*positive"),
    (YAML.replace("resolution: 0.5", "resolution: fine"), "resolution.*number"),
    (YAML.replace("[-1.0, 2.0, 0.0]", "[-1.0, 2.0]"), "origin.*3 numbers"),
    (YAML.replace("[-1.0, 2.0, 0.0]", "[-1.0, x, 0.0]"), "origin.*number"),
    (YAML.replace("free_thresh: 0.196", "free_thresh: 0.7"), "out of order"),
    (YAML.replace("occupied_thresh: 0.65", "occupied_thresh: 1.5"), r"occupied_thresh.*\[0, 1\]"),
    (YAML.replace("negate: 0", "negate: 2"), "negate"),
    (YAML + "mode: fancy\n", "mode"),
    (YAML.replace("image: hand.pgm", "image: ''"), "image"),
    ("- just\n- a list\n", "mapping"),
    ("image: [unclosed\n", "not valid YAML"),
]


@pytest.mark.parametrize(("text", "message"), BAD_YAML)
def test_bad_yaml_is_refused_with_a_message(text, message):
    with pytest.raises(MapFileError, match=message):
        load_map_bytes(text, P5)


@pytest.mark.parametrize(("image", "message"), [
    (b"", "empty"),
    (b"P5\n4 3\n255\n\x00\x01", "cannot read image"),  # truncated pixel data
    (b"not an image at all", "cannot read image"),
    (b"P5\n2 1\n65535\n\x00\x01\x00\x02", "unsupported image mode"),  # 16-bit
])
def test_bad_image_is_refused(image, message):
    with pytest.raises(MapFileError, match=message):
        load_map_bytes(YAML, image)


def test_missing_image_file_is_refused(tmp_path):
    (tmp_path / "m.yaml").write_text(YAML)
    with pytest.raises(MapFileError, match=r"hand\.pgm.*cannot be read"):
        load_map(tmp_path / "m.yaml")
    with pytest.raises(MapFileError, match="cannot read map YAML"):
        load_map(tmp_path / "absent.yaml")


@pytest.mark.parametrize(("side", "message"), [
    ("stations: {dock: {x: 0, y: 2.5}}\n", "start"),
    ("stations: {start: {x: 0, y: 2.5, yaw: up}}\n", "yaw.*number"),
    ("stations: {start: {x: 0}}\n", "pose"),
    ("stations: {start: {x: 50, y: 2.5}}\n", "outside the map"),
    ("stations: {start: [-0.5, 2.5, 0]}\nzones: [{kind: lava, polygon: [[0, 2], [1, 2], [1, 3]]}]\n", "kind"),
    ("stations: {start: [-0.5, 2.5, 0]}\nzones: [{kind: keepout, polygon: [[0, 2], [1, 2]]}]\n", "3"),
    ("stations: {start: [-0.5, 2.5, 0]}\nzones: [{kind: speed, polygon: [[0, 2], [1, 2], [1, 3]]}]\n",
     "max_speed_mps"),
    ("stations: {start: [-0.5, 2.5, 0]}\ncolour: red\n", "unknown key"),
])
def test_bad_side_file_is_refused(side, message):
    with pytest.raises(MapFileError, match=message):
        load_map_bytes(YAML, P5, side)


def test_side_file_list_pose_and_name():
    b = load_map_bytes(YAML, P5, "name: lab\nstations: {start: [-0.5, 2.5, 1.0]}\n")
    assert b.name == "lab" and b.stations["start"] == Pose2D(-0.5, 2.5, 1.0)
    with pytest.raises(KeyError, match="no station 'nowhere'"):
        b.station("nowhere")


def test_map_file_error_is_a_value_error():
    assert issubclass(MapFileError, ValueError)


def test_side_file_next_to_the_yaml_is_read_and_checked(tmp_path):
    (tmp_path / "hand.pgm").write_bytes(P5)
    (tmp_path / "hand.yaml").write_text(YAML)
    side = tmp_path / "hand.stations.yaml"
    side.write_text("stations: {start: [0.25, 2.25, 0.0], goal: [-0.75, 2.75, 3.0]}\n")
    b = load_map(tmp_path / "hand.yaml")
    assert b.meta.stations_from_file and set(b.stations) == {"start", "goal"}
    side.write_bytes(b"\xff\xfe not text")
    with pytest.raises(MapFileError, match="stations file"):
        load_map(tmp_path / "hand.yaml")
    side.write_text("stations: {goal: [0, 2.5, 0]}\n")
    with pytest.raises(MapFileError, match=r"hand\.yaml.*'start'"):
        load_map(tmp_path / "hand.yaml")


ABSURD = [
    (YAML.replace("resolution: 0.5", "resolution: 1.0e+300"), None, r"'resolution' must lie in \[0.005, 1"),
    (YAML.replace("resolution: 0.5", "resolution: 1.0e-9"), None, r"'resolution' must lie in \[0.005, 1"),
    (YAML.replace("[-1.0, 2.0, 0.0]", "[1.0e+308, 2.0, 0.0]"), None, "'origin' x and y must lie within"),
    (YAML.replace("[-1.0, 2.0, 0.0]", "[-1.0, -2.0e+5, 0.0]"), None, "'origin' x and y must lie within"),
    (YAML.replace("[-1.0, 2.0, 0.0]", "[-1.0, 2.0, 1.0e+308]"), None, "'origin' yaw must lie within"),
    (YAML, "stations: {start: [-0.5, 2.5, 1.0e+308]}\n", "'yaw' must lie within"),
    (YAML, "stations: {start: [-0.5, 2.5, 0]}\nzones: [{kind: keepout, polygon: [[0, 2], [1, 2], "
     "[1.0e+300, 3]]}]\n", "polygon coordinates must lie within"),
]


@pytest.mark.parametrize(("text", "side", "message"), ABSURD)
def test_absurd_map_values_are_refused_naming_the_key(text, side, message):
    with pytest.raises(MapFileError, match=message):
        load_map_bytes(text, P5, side)


def test_image_header_beyond_the_pixel_limit_is_refused_before_decoding():
    from robot.mapfile import MapTooLarge

    bomb = b"P5\n20000 20000\n255\n" + b"\0" * 8  # 27 bytes claiming 400 M pixels
    with pytest.raises(MapTooLarge, match="exceeds the limit of 16000000 pixels"):
        load_map_bytes(YAML, bomb)
    with pytest.raises(MapTooLarge, match="exceeds the limit of 11 pixels"):
        load_map_bytes(YAML, P5, max_pixels=11)  # 4 x 3
    assert load_map_bytes(YAML, P5, max_pixels=12).grid.data.shape == (3, 4)
    with pytest.raises(MapTooLarge):  # no limit given: Pillow's own bomb guard, still a MapFileError
        load_map_bytes(YAML, bomb, max_pixels=None)


def test_image_formats_that_run_helper_programs_are_not_read():
    buf = io.BytesIO()
    Image.new("L", (4, 3), 254).save(buf, format="EPS")  # Pillow would hand this to Ghostscript
    with pytest.raises(MapFileError, match="cannot read image"):
        load_map_bytes(YAML, buf.getvalue())


@pytest.mark.parametrize("name", ["../x.pgm", "/etc/x.pgm", "a/b.pgm", "..", ".hidden.pgm", "a\0b.pgm",
                                  "a\\b.pgm", "C:x.pgm", "", "x" * 200])
def test_upload_image_name_must_be_a_plain_file_name(name):
    from robot.mapfile import check_image_name

    with pytest.raises(MapFileError, match="'image'"):
        check_image_name(name)
    assert check_image_name("my map_v2.pgm") == "my map_v2.pgm"
