"""The tracking overlay: caption legibility and the calibration layer's geometry.

Captions are measured on the rendered pixels (glyph heights, glyph and counter counts, contrast), not on
the font's metrics. The calibration layer is checked against the synthetic camera's own projection
(:func:`odin_id.video.calibration.project_surface_points`, the 3-D pinhole + lens path), while the layer
draws through the fitted homography's inverse and :func:`distort_pixels`.
"""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from odin_id.runs import CameraSetup, PoolGeometry
from odin_id.video.calibration import fit_surface_homography, overhead_camera, project_surface_points
from odin_id.video.overlay import (
    CLICKED_BGR,
    OUTLINE_BGR,
    REPROJECTED_BGR,
    calibration_layer,
    caption_font_px,
    draw_caption,
    draw_frame,
)

SIZES = [(640, 360), (3840, 2160)]

# every glyph is one connected piece, and the counters (holes) are the same in any sans font:
# B 2, O 1, A 1, R 1, D 1, 8 2, 6 1, 9 1, O 1, P 1
CAPTION = "BOARD 869 HOP"
N_GLYPHS = 11
N_HOLES = 12


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory):
    """A folder under the pytest basetemp a person can open after the run."""
    d = tmp_path_factory.getbasetemp() / "overlay-artefacts"
    d.mkdir(exist_ok=True)
    print(f"\noverlay test artefacts: {d}")
    return d


def _save(img, name, tmp_path, artefacts):
    for folder in (tmp_path, artefacts):
        assert cv2.imwrite(str(folder / name), img)


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_caption_is_legible(size, tmp_path, artefacts):
    """A caption on bright noisy water (the worst case for white text): every glyph is at least
    max(12 px, 2 % of the frame height) tall, the glyphs neither merge nor break (one piece each), the
    counters stay open (the holes of O, D, 8, 0, B, P), and the text stands >= 150 grey levels above
    its box."""
    w, h = size
    rng = np.random.default_rng(1)
    frame = rng.integers(150, 256, (h, w, 3), dtype=np.uint8)
    fp = caption_font_px(h)
    x0, y0, x1, y1 = draw_caption(frame, CAPTION, (fp // 2, fp // 2))
    crop = frame[y0:y1, x0:x1]
    _save(crop, f"caption_{w}x{h}.png", tmp_path, artefacts)
    _save(
        frame[: 3 * (y1 - y0), : min(w, 2 * (x1 - x0))], f"caption_{w}x{h}_context.png", tmp_path, artefacts
    )

    gray = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)
    ink = (gray >= 160).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(ink, connectivity=8)
    heights = stats[1:, cv2.CC_STAT_HEIGHT]
    print(f"{w}x{h}: font {fp} px, glyph heights {sorted(set(heights.tolist()))} px")
    assert n - 1 == N_GLYPHS
    assert heights.min() >= max(12, 0.02 * h)
    n_bg, _ = cv2.connectedComponents(1 - ink, connectivity=4)
    assert n_bg - 2 == N_HOLES  # label 0 is the ink, one component is the box around the glyphs

    near = cv2.dilate(ink, np.ones((5, 5), np.uint8)).astype(bool)
    box = gray[~near]
    core = gray[cv2.erode(ink, np.ones((2, 2), np.uint8)).astype(bool) | (ink.astype(bool) & (fp < 30))]
    assert np.median(core) - np.percentile(box, 99) >= 150


def test_caption_wraps_to_the_frame():
    """A caption longer than the frame is wrapped at spaces into lines that fit (box inside the frame)."""
    frame = np.zeros((360, 640, 3), np.uint8)
    text = (
        "pool outline, 1 m grid, calibration points: o clicked, + reprojected, line = the miss of each point"
    )
    x0, y0, x1, y1 = draw_caption(frame, text, (6, 6))
    assert 0 <= x0 < x1 <= 640 and y1 - y0 >= 2 * caption_font_px(360)


# -- the calibration layer ---------------------------------------------------------------------------

POOL = PoolGeometry(12.0, 8.0, 2.0)
LENSES = {
    "standard": (-0.22, 0.05, 0.001, -0.001, 0.0),
    "fisheye": (0.05, -0.02, 0.004, 0.0),
    "none": None,
}


def _scene(lens):
    """A tilted camera 6 m above a 12 x 8 m pool, the homography fitted on exact surface points, and
    five calibration points, the last one typed 0.3 m off in x."""
    D = LENSES[lens]
    cam = overhead_camera(
        (6.0, 4.0, 6.0), size=(1280, 720), tilt_deg=(4.0, 2.0), distortion=(0,) * 5 if D is None else D
    )
    gx, gy = np.meshgrid(np.linspace(0, 12, 7), np.linspace(0, 8, 5))
    nodes = np.column_stack([gx.ravel(), gy.ravel()])
    K = None if D is None else cam.matrix
    hom = fit_surface_homography(project_surface_points(nodes, cam), nodes, K, D)
    true = np.array([[1.5, 1.5], [10.5, 1.5], [10.5, 6.5], [1.5, 6.5], [3.5, 2.5]])
    typed = true.copy()
    typed[4, 0] += 0.3
    clicked = project_surface_points(true, cam)
    setup = CameraSetup(cam.position_m, clicked, typed, K, None if D is None else cam.distortion)
    layer = calibration_layer(cam.size, hom, setup, POOL, clicked, typed)
    return cam, layer, clicked, typed


def _colour(layer):
    """The layer's own (un-premultiplied) colour and its coverage."""
    a = layer.alpha.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(a[..., None] > 0, layer.image * 255.0 / a[..., None], 0.0)
    return c, a


def _near(p, boxes, r):
    return any(b[0] - r <= p[0] <= b[2] + r and b[1] - r <= p[1] <= b[3] + r for b in boxes)


def _window(arr, p, r):
    u, v = int(round(p[0])), int(round(p[1]))
    return arr[v - r : v + r + 1, u - r : u + r + 1]


@pytest.mark.parametrize("lens", sorted(LENSES))
def test_grid_and_outline_follow_the_camera(lens, tmp_path, artefacts):
    """Every visible grid node, and every half-metre point along the grid lines, has a grid pixel within
    1 px (3 x 3 window) of its true projection; cell centres stay clear; the outline passes within 1 px
    of the true corners and edge midpoints. Points under a caption or a calibration marker are skipped."""
    cam, layer, clicked, _ = _scene(lens)
    c, a = _colour(layer)
    w, h = cam.size
    grid_px = (a >= 40) & (np.ptp(c, axis=2) < 30) & (c.min(axis=2) > 200)
    outline_px = (a >= 200) & (np.abs(c - OUTLINE_BGR).max(axis=2) < 40)

    def clear(p, pad):
        return (
            pad <= p[0] < w - pad
            and pad <= p[1] < h - pad
            and not _near(p, layer.text_boxes, pad)
            and np.min(np.hypot(*(clicked - p).T)) > 40
        )

    xs, ys = np.arange(1.0, 12.0, 0.5), np.arange(1.0, 8.0, 0.5)
    on_line = np.array([(x, y) for x in xs for y in ys if x % 1 == 0 or y % 1 == 0])
    checked = 0
    for p in project_surface_points(on_line, cam):
        if clear(p, 4):
            assert _window(grid_px, p, 1).any(), p
            checked += 1
    assert checked > 100
    centres = np.array([(x, y) for x in np.arange(0.5, 12, 1.0) for y in np.arange(0.5, 8, 1.0)])
    for p in project_surface_points(centres, cam):
        if clear(p, 4):
            assert not _window(a > 0, p, 3).any(), p
    L, W = POOL.length_m, POOL.width_m
    edge = [(L, 0), (L, W), (0, W), (L / 2, 0), (L, W / 2), (L / 2, W), (0, W / 2)]
    checked = 0
    for p in project_surface_points(np.array(edge, float), cam):
        if not _near(p, layer.text_boxes, 4):
            assert _window(outline_px, p, 1).any(), p
            checked += 1
    assert checked >= 5
    frame = np.full((h, w, 3), (120, 90, 40), np.uint8)
    _save(layer.composite(frame), f"calibration_layer_{lens}.png", tmp_path, artefacts)


def _centroid(mask, p, r):
    ys, xs = np.nonzero(_window(mask, p, r))
    u, v = int(round(p[0])), int(round(p[1]))
    return np.array([xs.mean() + u - r, ys.mean() + v - r])


@pytest.mark.parametrize("lens", ["standard", "none"])
def test_a_mistyped_point_shows_its_miss(lens):
    """A point typed 0.3 m off: its circle is centred on the clicked pixel, its cross on the camera's
    projection of the typed coordinate, so the drawn miss equals the true projected miss (+- 1 px);
    correctly typed points show circle and cross together."""
    cam, layer, clicked, typed = _scene(lens)
    c, a = _colour(layer)
    circle = (a >= 200) & (np.abs(c - CLICKED_BGR).max(axis=2) < 40)
    cross = (a >= 200) & (np.abs(c - REPROJECTED_BGR).max(axis=2) < 40)
    truth = project_surface_points(typed, cam)
    r = int(caption_font_px(cam.size[1]))
    miss = np.hypot(*(truth[4] - clicked[4]))
    assert miss > 10
    o = _centroid(circle, clicked[4], r)
    x = _centroid(cross, truth[4], r)
    assert np.hypot(*(o - clicked[4])) < 0.7 and np.hypot(*(x - truth[4])) < 0.7
    assert abs(np.hypot(*(x - o)) - miss) < 1.0
    for i in range(4):
        assert np.hypot(*(_centroid(cross, clicked[i], r) - clicked[i])) < 0.7


def test_draw_frame_composites_the_layer_over_the_frame():
    """draw_frame(..., layer=) gives frame (1 - alpha) + layer colour alpha (the "over" operator, computed
    here in floating point) away from the per-frame drawings (+- 1 grey level)."""
    cam, layer, _, _ = _scene("standard")
    w, h = cam.size
    rng = np.random.default_rng(2)
    frame = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    c, a = _colour(layer)
    want = frame * (1 - a[..., None] / 255) + c * (a[..., None] / 255)
    nan = np.full(1, np.nan)
    px = SimpleNamespace(
        u_px=nan, v_px=nan, radius_px=nan, lost=np.ones(1, bool), marker_angle_rad=nan,
        marker_confidence=np.zeros(1), pred_u_px=nan, pred_v_px=nan, gate_px=nan,
    )  # fmt: skip
    row = {"lost": True, "t_s": 1.5}
    out = draw_frame(frame.copy(), 0, px, row, layer=layer)
    fp = caption_font_px(h)
    below = slice(3 * fp, None)  # under the per-frame caption
    assert np.abs(out[below].astype(float) - want[below]).max() <= 1.0
    assert (out[:fp, fp : 2 * fp] != frame[:fp, fp : 2 * fp]).any()  # the caption was drawn
