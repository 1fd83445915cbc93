"""Tests of kilo_env.rendering: frames, the background cache, the window, animations."""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest
from PIL import Image

from kilo_env.atomic import RECORD_NAME
from kilo_env.fields import LIGHT_MAX, Field, make_field
from kilo_env.rendering import VIRIDIS_STOPS, HumanWindow, Renderer, colormap, save_animation

SIZE = 240
EXTENT = 0.7


def _renderer(field: object = "radial", **kw: object) -> Renderer:
    return Renderer(make_field(field), size_px=SIZE, extent_m=EXTENT, **kw)


def _pixel(x_m: float, y_m: float) -> tuple[int, int]:
    """(row, col) of the pixel containing the point (x_m, y_m)."""
    scale = SIZE / (2 * EXTENT)
    return int((EXTENT - y_m) * scale), int((x_m + EXTENT) * scale)


def _empty(r: Renderer, t_s: float = 0.0) -> np.ndarray:
    return r.frame(np.zeros((0, 2)), np.zeros(0), t_s=t_s)


def _red(frame: np.ndarray) -> np.ndarray:
    rgb = frame.astype(int)
    return (rgb[..., 0] > 180) & (rgb[..., 1] < 90) & (rgb[..., 2] < 90)


class DriftingRamp(Field):
    """A toy time-varying field: a ramp in x whose position drifts with time."""

    time_varying = True
    name = "drifting-ramp"

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        return np.clip(500.0 + 900.0 * (points[..., 0] - 0.05 * t_s), 0.0, LIGHT_MAX)


# ---------------------------------------------------------------------- frames


def test_frame_shape_and_dtype() -> None:
    r = Renderer(make_field("radial"))
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.3, 0.3, (40, 2))
    frame = r.frame(pos, rng.uniform(0, 1023, 40), links=(np.array([0, 1]), np.array([2, 3])))
    assert frame.shape == (480, 480, 3)
    assert frame.dtype == np.uint8
    small = _renderer().frame(pos, np.zeros(40), t_s=12.0, title="x")
    assert small.shape == (SIZE, SIZE, 3) and small.dtype == np.uint8


def test_robot_changes_pixel_at_its_position() -> None:
    r = _renderer()
    where = (0.2, -0.1)
    empty = _empty(r)
    frame = r.frame(np.array([where]), np.array([512.0]))
    row, col = _pixel(*where)
    assert np.abs(frame[row, col].astype(int) - empty[row, col].astype(int)).sum() > 60
    # The fill is the colour map of the estimate, and far away nothing changed.
    assert np.abs(frame[row, col].astype(int) - colormap(512.0).astype(int)).max() <= 2
    far_row, far_col = _pixel(-0.3, 0.3)
    assert np.array_equal(frame[far_row, far_col], empty[far_row, far_col])


def test_estimates_give_clearly_different_colours() -> None:
    r = _renderer()
    a, b = (-0.2, 0.0), (0.2, 0.0)
    frame = r.frame(np.array([a, b]), np.array([0.0, 1023.0]))
    ca, cb = frame[_pixel(*a)].astype(int), frame[_pixel(*b)].astype(int)
    assert np.abs(ca - cb).sum() > 200
    assert np.abs(ca - VIRIDIS_STOPS[0]).max() <= 2
    assert np.abs(cb - VIRIDIS_STOPS[-1]).max() <= 2


def test_colormap_endpoints_and_clipping() -> None:
    lut = colormap(np.array([-50.0, 0.0, LIGHT_MAX / 2, LIGHT_MAX, 5000.0]))
    assert lut.dtype == np.uint8 and lut.shape == (5, 3)
    assert np.array_equal(lut[0], lut[1]) and np.array_equal(lut[3], lut[4])
    assert np.array_equal(lut[1], VIRIDIS_STOPS[0].astype(np.uint8))
    assert np.array_equal(lut[3], VIRIDIS_STOPS[-1].astype(np.uint8))
    assert np.array_equal(lut[2], VIRIDIS_STOPS[4].astype(np.uint8))


def test_robot_disk_has_its_true_radius() -> None:
    r = _renderer(r_robot_m=0.05)  # 0.05 m = 8.6 px at this scale
    frame = r.frame(np.array([[0.0, 0.0]]), np.array([1023.0]))
    yellow = np.all(np.abs(frame.astype(int) - VIRIDIS_STOPS[-1]) <= 3, axis=-1)
    yellow[:, SIZE * 3 // 4 :] = False  # not the colour bar
    rows = np.flatnonzero(yellow.any(axis=1))
    diameter_px = rows.max() - rows.min() + 1
    expected = 2 * 0.05 * SIZE / (2 * EXTENT)
    assert expected - 4 <= diameter_px <= expected + 1


@pytest.mark.parametrize(
    ("where", "side"),
    [((2.0, 0.1), "right"), ((-5.0, -0.2), "left"), ((0.1, 3.0), "top"), ((0.0, -0.9), "bottom")],
)
def test_off_view_robot_is_drawn_at_the_edge_in_red(where: tuple[float, float], side: str) -> None:
    r = _renderer()
    assert not _red(_empty(r)).any()
    red = _red(r.frame(np.array([where]), np.array([300.0])))
    band = 20
    strips = {
        "right": red[:, -band:],
        "left": red[:, :band],
        "top": red[:band, :],
        "bottom": red[-band:, :],
    }
    assert strips[side].sum() >= 6
    assert strips[side].sum() == red.sum()  # all of it at that edge


def test_in_view_robot_has_no_red_outline() -> None:
    r = _renderer()
    assert not _red(r.frame(np.array([[0.6, 0.0]]), np.array([300.0]))).any()


def test_links_are_drawn_between_robots() -> None:
    r = _renderer()
    pos = np.array([[-0.3, -0.25], [0.3, -0.25]])
    est = np.array([400.0, 400.0])
    plain = r.frame(pos, est)
    linked = r.frame(pos, est, links=(np.array([0]), np.array([1])))
    mid = _pixel(0.0, -0.25)
    assert np.abs(linked[mid].astype(int) - plain[mid].astype(int)).sum() > 60
    also = r.frame(pos, est, links=np.array([[0, 1]]))
    assert np.array_equal(also, linked)


def test_header_shows_the_time() -> None:
    r = _renderer()
    a, b = _empty(r, t_s=0.0), _empty(r, t_s=987.0)
    header = slice(0, 20), slice(0, SIZE // 2)
    assert not np.array_equal(a[header], b[header])
    titled = r.frame(np.zeros((0, 2)), np.zeros(0), t_s=0.0, title="hello")
    assert not np.array_equal(a[header], titled[header])
    below = slice(30, SIZE), slice(0, SIZE // 2)
    assert np.array_equal(a[below], b[below])


def test_background_shows_field_contour_and_roi() -> None:
    r = _renderer()
    bg = r.background().astype(int)
    centre, corner = bg[_pixel(0.0, 0.0)], bg[_pixel(-0.6, -0.6)]
    assert centre.sum() > corner.sum() + 150  # bright where the light is
    # The mean contour of the radial field is a circle of radius ~0.344 m.
    radius = r.field.gt_coordinate()
    on = bg[_pixel(radius, 0.0)]
    assert on[0] > 200 and on[2] > 150 and on[1] < 140  # magenta
    off = bg[_pixel(radius - 0.05, 0.0)]
    assert off[1] > 100 or off[2] < 150
    # The ROI edge is drawn (dashed): some light pixels on the column x = -0.45.
    col = _pixel(0.0, 0.0)[0] - int(0.45 * SIZE / (2 * EXTENT))
    column = bg[:, col]
    assert (column.min(axis=1) > 180).sum() > 20


# ---------------------------------------------------------------------- background cache


def test_background_cached_for_static_field() -> None:
    calls = []

    def fn(points: np.ndarray) -> np.ndarray:
        calls.append(points.shape)
        return 1023.0 - 900.0 * np.hypot(points[..., 0], points[..., 1])

    r = _renderer(fn)
    first = r.background(0.0)
    n_calls = len(calls)
    assert r.background(50.0) is first
    for t in (0.0, 10.0, 20.0):
        r.frame(np.array([[0.0, 0.0]]), np.array([100.0]), t_s=t)
    assert r.background(99.0) is first
    assert len(calls) == n_calls
    assert not first.flags.writeable


def test_background_recomputed_for_time_varying_field() -> None:
    r = _renderer(DriftingRamp())
    bg0 = r.background(0.0)
    assert r.background(0.0) is bg0  # the same time: reused
    bg1 = r.background(4.0)
    assert bg1 is not bg0
    assert not np.array_equal(bg0, bg1)
    f0 = _empty(r, t_s=0.0)
    f1 = _empty(r, t_s=4.0)
    probe = _pixel(-0.3, -0.3)  # the mean contour stays at x = 0, the light here drops
    assert np.abs(f0[probe].astype(int) - f1[probe].astype(int)).sum() > 30


# ---------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("positions", "estimates", "match"),
    [
        (np.zeros((3, 3)), np.zeros(3), "shape"),
        (np.zeros(4), np.zeros(2), "shape"),
        (np.zeros((3, 2)), np.zeros(4), "estimates"),
        (np.zeros((3, 2)), np.zeros((3, 1)), "estimates"),
        (np.array([[0.0, 0.0], [np.nan, 0.1], [0.2, np.inf]]), np.zeros(3), r"\[1, 2\]"),
        (np.zeros((2, 2)), np.array([1.0, np.nan]), "non-finite"),
        ([["a", "b"]], np.zeros(1), "numeric"),
    ],
)
def test_invalid_frame_inputs_raise(positions: object, estimates: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _renderer().frame(positions, estimates)


def test_nonfinite_positions_error_names_them() -> None:
    pos = np.zeros((5, 2))
    pos[3, 0] = np.nan
    with pytest.raises(ValueError, match=r"positions.*\[3\].*non-finite"):
        _renderer().frame(pos, np.zeros(5))


@pytest.mark.parametrize(
    "links",
    [
        (np.array([0, 1]), np.array([1])),
        (np.array([0]), np.array([5])),
        (np.array([-1]), np.array([0])),
        (np.array([0.5]), np.array([1.0])),
        np.zeros((2, 3), dtype=int),
        "nope",
    ],
)
def test_invalid_links_raise(links: object) -> None:
    with pytest.raises(ValueError, match="links"):
        _renderer().frame(np.zeros((3, 2)), np.zeros(3), links=links)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"size_px": 10},
        {"size_px": 100.5},
        {"extent_m": 0.0},
        {"r_robot_m": -1.0},
        {"extent_m": float("nan")},
    ],
)
def test_invalid_renderer_arguments_raise(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        Renderer(make_field("radial"), **kwargs)


def test_invalid_time_raises() -> None:
    with pytest.raises(ValueError, match="t_s"):
        _renderer().frame(np.zeros((1, 2)), np.zeros(1), t_s=float("inf"))


# ---------------------------------------------------------------------- window


def _frame(value: int = 0) -> np.ndarray:
    return np.full((64, 80, 3), value, dtype=np.uint8)


def test_human_window_runs_with_dummy_driver(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    window = HumanWindow(title="test")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        window.show(_frame(10))
        assert window.is_open
        window.show(_frame(200))
        window.show(np.zeros((32, 32, 3), dtype=np.uint8))  # a new size reopens
        assert window.is_open and not window.disabled
        window.close()
        window.close()
    assert not window.is_open


def test_human_window_rejects_bad_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    with pytest.raises(ValueError, match="frame"):
        HumanWindow().show(np.zeros((10, 10), dtype=np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        HumanWindow().show(np.zeros((10, 10, 3), dtype=np.float64))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="display detection is Linux's")
def test_human_window_headless_warns_once_and_does_nothing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(var, raising=False)
    window = HumanWindow()
    with pytest.warns(RuntimeWarning, match="display"):
        window.show(_frame())
    assert window.disabled and not window.is_open
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        window.show(_frame())  # no second warning, no error
        window.close()


def test_human_window_without_pygame_warns(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setitem(sys.modules, "pygame", None)  # makes `import pygame` fail
    window = HumanWindow()
    with pytest.warns(RuntimeWarning, match="pygame"):
        window.show(_frame())
    assert window.disabled


def test_human_window_when_display_fails_warns(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "no-such-driver")
    window = HumanWindow()
    with pytest.warns(RuntimeWarning, match="could not open"):
        window.show(_frame())
    assert window.disabled
    window.close()


# ---------------------------------------------------------------------- animations


def _frames(n: int) -> list[np.ndarray]:
    return [np.full((24, 32, 3), 20 * k, dtype=np.uint8) for k in range(n)]


def test_save_gif_round_trip(tmp_path) -> None:
    path = save_animation(_frames(5), tmp_path / "sub" / "dir" / "anim.gif", fps=5)
    assert path == tmp_path / "sub" / "dir" / "anim.gif" and path.is_file()
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.n_frames == 5
        assert im.size == (32, 24)
        assert im.info.get("loop") == 0
        assert im.info.get("duration") == 200
    assert sorted(p.name for p in path.parent.iterdir() if p.name != RECORD_NAME) == ["anim.gif"]


def test_save_png_is_last_frame(tmp_path) -> None:
    frames = _frames(3)
    path = save_animation(frames, str(tmp_path / "last.PNG"))
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert np.array_equal(np.asarray(im.convert("RGB")), frames[-1])
    assert [p.name for p in tmp_path.iterdir() if p.name != RECORD_NAME] == ["last.PNG"]


def test_save_overwrites_atomically(tmp_path) -> None:
    path = tmp_path / "a.gif"
    save_animation(_frames(2), path)
    save_animation(_frames(4), path)
    with Image.open(path) as im:
        assert im.n_frames == 4
    assert [p.name for p in tmp_path.iterdir() if p.name != RECORD_NAME] == ["a.gif"]


def test_save_failure_leaves_no_temp_file(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args: object, **kwargs: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        save_animation(_frames(2), tmp_path / "x.gif")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("frames", "name", "match"),
    [
        ([], "a.gif", "empty"),
        (None, "a.avi", "must end in"),
        (None, "noext", "must end in"),
        ([np.zeros((4, 4), dtype=np.uint8)], "a.gif", "frame"),
        (
            [np.zeros((4, 4, 3), dtype=np.uint8), np.zeros((5, 4, 3), dtype=np.uint8)],
            "a.gif",
            "same shape",
        ),
    ],
)
def test_save_rejects_bad_input(tmp_path, frames: object, name: str, match: str) -> None:
    frames = _frames(2) if frames is None else frames
    with pytest.raises(ValueError, match=match):
        save_animation(frames, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_save_rejects_bad_fps(tmp_path) -> None:
    with pytest.raises(ValueError, match="fps"):
        save_animation(_frames(2), tmp_path / "a.gif", fps=0)


def test_save_mp4_without_ffmpeg_says_what_to_do(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(ValueError, match=r"imageio.*\.gif"):
        save_animation(_frames(2), tmp_path / "a.mp4")
    assert list(tmp_path.iterdir()) == []
