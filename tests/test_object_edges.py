"""Object edges (evidence/object_edges.py): a dark object's outline beside the shadow it casts."""

import cv2
import numpy as np
import pytest

from multilog_bpy.evidence import ContourMesh, image_edges
from multilog_bpy.evidence.object_edges import object_edges, shadow_free_discriminant
from multilog_bpy.evidence.session import SceneObject, frame_silhouettes
from multilog_bpy.tuning.contour_fit import ContourImage, ContourObjective, EdgeTerm, fit_contours
from multilog_bpy.tuning.search import apply_correction
from multilog_bpy.tuning.synthetic import floor_image, make_problem, render_photo, reprojection_error_px

DARK_BGR = (110, 80, 50)  # a dark blue crate, as in the demo studio
FLOOR = 140.0


def test_the_discriminant_does_not_see_a_shadow():
    rng = np.random.default_rng(0)
    inside = np.array(DARK_BGR, float) + rng.normal(0, 2, (400, 3))
    floor = np.full((400, 3), FLOOR) + rng.normal(0, 2, (400, 3))
    w, mo, sep = shadow_free_discriminant(inside, floor)
    assert mo == pytest.approx(floor.mean(0))
    assert (inside.mean(0) - mo) @ w == pytest.approx(1.0, abs=1e-9)
    # every shade of the floor colour projects where the floor does: 45 % of it (a shadow) and 120 %
    for shade in (0.45, 1.2):
        assert (shade * mo - mo) @ w == pytest.approx(0.0, abs=1e-9)
    assert sep > 10
    # a grey object on the grey floor (only darker) has nothing left to separate on that plane
    assert shadow_free_discriminant(np.full((50, 3), 60.0) + rng.normal(0, 2, (50, 3)), floor)[2] < 1.5


def straight_edge_photo(edge_x: float, shadow_px: float, seed: int = 0) -> np.ndarray:
    """A grey floor with a dark object on rows 20..99 from x = 29.5 to ``edge_x`` (px, area-sampled), its
    shadow a ``shadow_px`` wide band right of it (the floor at 45 %, blurred by 1 px), a dark floor line
    on columns 170..175, noise of 2 levels."""
    H, W = 120, 200
    x = np.arange(W) - 0.5  # pixel x covers [x - 0.5, x + 0.5]
    rows = ((np.arange(H) >= 20) & (np.arange(H) < 100)).astype(float)[:, None]
    cover = (rows * np.clip(edge_x - x, 0, 1) * (x >= 29))[:, :, None]
    shade = (rows * np.clip(edge_x + shadow_px - x, 0, 1) * (x >= 29)).astype(np.float32)
    shade = cv2.GaussianBlur(shade, (0, 0), 1.0)[:, :, None]
    img = np.full((H, W, 3), FLOOR) * (1 - 0.55 * shade)
    img[:, 170:176] = 80.0
    img = img * (1 - cover) + np.array(DARK_BGR, float) * cover
    img += np.random.default_rng(seed).normal(0, 2, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def test_a_dark_object_beside_its_shadow_by_hand():
    edge_x = 100.3  # the outline, between pixel 100 (80 % object) and 101
    photo = straight_edge_photo(edge_x, shadow_px=2.0)
    sil = np.zeros(photo.shape[:2], bool)
    sil[20:100, 30:99] = True  # the start pose's silhouette: 1.8 px short of the outline on its right side
    right = lambda em: ((em.points_px[:, 1] > 30) & (em.points_px[:, 1] < 90)  # noqa: E731
                        & (np.abs(em.points_px[:, 0] - edge_x) < 4))
    plain = image_edges(photo)
    x_plain = np.median(plain.points_px[right(plain), 0])
    assert x_plain - edge_x > 0.6  # the shadow's edge against the lit floor pulls the plain edge outwards
    obj = object_edges(photo, [sil], [1000.0], fallback=plain)
    x_obj = obj.points_px[right(obj), 0]
    assert len(x_obj) >= 55  # one per row
    assert abs(np.median(x_obj) - edge_x) < 0.15
    # the object's band owns its outline: none of the plain (shadow) edges are kept there
    assert np.all(np.abs(x_obj - edge_x) < 0.5)
    # away from the object's outline the plain edges stay: the floor line's
    line = {tuple(p) for p in plain.points_px[plain.points_px[:, 0] > 160].round(6)}
    assert len(line) > 100 and line <= {tuple(p) for p in obj.points_px.round(6)}


@pytest.fixture(scope="module")
def shadowed():
    pb = make_problem(n_images=6, ragged_px=2.5, seed=3)
    room = floor_image(pb.camera, seed=1)
    colours = {"box": DARK_BGR, "pallet": (95, 70, 45), "cube": (120, 85, 40)}
    times = np.linspace(0.6, 9.6, 6)
    photos = [render_photo(pb, t, room, seed=k, colours=colours, shadow_px=(0.0, 2.0)) for k, t in enumerate(times)]
    objects = {n: SceneObject(n, o.mesh, ContourMesh.from_mesh(pb.meshes[n]), o.track, o.T_marker_model)
               for n, o in pb.objects.items()}
    return pb, times, photos, objects


def test_the_fit_beside_shadows_is_biased_on_plain_edges_and_not_on_object_edges(shadowed):
    # dark objects on a grey floor, each casting a shadow 2 px down: the tuning starts 0.64 px off
    pb, times, photos, objects = shadowed
    T0, off0 = apply_correction(pb.T_mocap_cam, pb.clock_offset_s,
                                0.1 * np.array([-17.32, 17.32, 17.32, -0.1732, 0.1732, 0.1732, -20.0]))
    assert reprojection_error_px(pb, T0, off0) == pytest.approx(0.64, abs=0.01)
    errors = {}
    for model in ("plain", "object"):
        images = []
        for k, (t, photo) in enumerate(zip(times, photos, strict=True)):
            edges = image_edges(photo)
            if model == "object":  # looked for near the silhouettes at the start pose, as tune does
                sils, depths = frame_silhouettes(pb.camera, T0, objects, float(t) + off0, 0.05)
                edges = object_edges(photo, sils, depths, fallback=edges)
            images.append(ContourImage(f"frames/{k:04d}.png", float(t), tuple(objects), (EdgeTerm(edges),),
                                       fine_outline=True))
        res = fit_contours(ContourObjective(pb.camera, images, objects), T0, off0)
        errors[model] = reprojection_error_px(pb, res.T_mocap_cam, res.clock_offset_s)
    print(f"plain edges {errors['plain']:.3f} px, object edges {errors['object']:.3f} px")
    assert errors["plain"] > 0.5  # pulled onto the shadows: worse than where it started
    assert errors["object"] < 0.12


def test_the_discriminant_image_is_bounded_so_a_huge_step_gives_one_edge():
    """A colour far from both samples (p = 120, i.e. 30600 levels) beside the surroundings: unbounded, the
    edges' int16 Sobel gradients wrap and the one step reads as two edges; bounded (P_RANGE) it is one
    edge at the step, x = 19.5."""
    from multilog_bpy.evidence.edges import image_edges
    from multilog_bpy.evidence.object_edges import P_RANGE, discriminant_image

    H, W = 20, 40
    c = np.zeros((H, W, 3))
    c[:, 20:] = (120.0, 0.0, 0.0)                       # (c - mean) @ w = 120 there with w = x
    w = np.array([1.0, 0.0, 0.0])
    p = discriminant_image(c.reshape(-1, 3), np.zeros(3), w, (H, W))
    assert p.dtype == np.float32 and p.min() == 0.0 and p.max() == P_RANGE[1] * 255.0
    def columns(img):
        return sorted({round(float(x), 1) for x in image_edges(img, sigma_px=1.0, low=15.0, high=40.0).points_px[:, 0]})
    assert columns(p) == [19.5]
    raw = (c[:, :, 0] * 255.0).astype(np.float32)        # the same without the bound
    assert len(columns(raw)) > 1
