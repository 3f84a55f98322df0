"""Baselines as world generators: geometry, seeding, and the shared metric path."""

import numpy as np
import pytest
from scipy.spatial import Delaunay

from mdjax import baselines, estimators
from mdjax.tasks import SearchVolume, parse_task

POLY = [[0, 0], [4, 0], [5, 3], [2, 4], [-1, 2]]          # convex, CCW
GT = [1.0, 1.0, 0.0, 2.0, 2.5, 0.8]


def make_task(**extra):
    obj = {"task_id": "t", "room": "bedroom", "object": "bed", "gt_boxes": [GT],
           "search_volume": {"polygon": POLY, "z": [0.0, 2.5]}, "start": [2.0, -1.0, 0.0]}
    obj.update(extra)
    return parse_task(obj)


def valid(w):
    return w[w[:, 3] != -1]


def aabb(points):
    return np.r_[points[:, :3].min(0), points[:, :3].max(0)]


def test_render_box_surface_and_spacing():
    pts = baselines.render_box(GT, 1, spacing=0.05)
    np.testing.assert_allclose(aabb(pts), GT, atol=1e-6)
    assert (pts[:, 3] == 1).all()
    corners = np.array(np.meshgrid([1, 2], [1, 2.5], [0, 0.8], indexing="ij")).reshape(3, -1).T
    for c in corners:
        assert np.min(np.abs(pts[:, :3] - c).sum(1)) < 1e-6
    # Every point lies on a face of the box.
    lo, hi = np.array(GT[:3]), np.array(GT[3:])
    on_face = np.any(np.isclose(pts[:, :3], lo, atol=1e-6) | np.isclose(pts[:, :3], hi, atol=1e-6), axis=1)
    assert on_face.all()
    # Neighbouring grid step along x on the bottom face is at most the spacing.
    xs = np.unique(pts[(pts[:, 2] == 0) & (pts[:, 1] == 1.0), 0])
    assert np.diff(xs).max() <= 0.05 + 1e-6


def test_no_generation_is_empty():
    w = baselines.no_generation(make_task(), num_samples=3)
    assert w.shape == (3, 1, 4) and (w[..., 3] == -1).all()
    assert estimators.p_det(w, "bed").value == 0.0


def test_uniform_random_geometry_and_seeding():
    task = make_task()
    w = baselines.uniform_random(task, num_samples=100, seed=3)
    assert w.shape[0] == 100 and w.dtype == np.float32
    tri = Delaunay(np.array(POLY, float))
    size = np.array(baselines.CLASS_SIZES["bed"])          # class-typical, not the GT box's
    centres = []
    for world in w:
        b = aabb(valid(world))
        np.testing.assert_allclose(b[3:] - b[:3], size, atol=1e-5)
        assert b[2] == pytest.approx(0.0, abs=1e-6)          # a bed rests on the floor (height="rule")
        centres.append(0.5 * (b[:2] + b[3:5]))
        assert (valid(world)[:, 3] == task.label).all()
    centres = np.array(centres)
    assert (tri.find_simplex(centres) >= 0).all()
    np.testing.assert_array_equal(w, baselines.uniform_random(task, num_samples=100, seed=3))
    assert not np.array_equal(w, baselines.uniform_random(task, num_samples=100, seed=4))
    assert estimators.p_det(w, "bed").value == 1.0
    # Roughly uniform: the mean centre is near the polygon's area centroid.
    np.testing.assert_allclose(centres.mean(0), SearchVolume.parse({"polygon": POLY, "z": [0, 1]}).centroid[:2],
                               atol=0.35)


def test_uniform_random_volume_height():
    w = baselines.uniform_random(make_task(), num_samples=20, seed=0, height="volume")
    bottoms = []
    for world in w:
        b = aabb(valid(world))
        assert 0.0 - 1e-6 <= b[2] and b[5] <= 2.5 + 1e-6
        bottoms.append(b[2])
    assert np.ptp(bottoms) > 0.5                              # drawn, not fixed


def test_non_floor_class_lies_in_the_volume_and_centroid_uses_the_same_rule():
    task = make_task(object="tv", search_volume={"polygon": POLY, "z": [0.5, 2.5]})
    h = baselines.CLASS_SIZES["tv"][2]
    for world in baselines.uniform_random(task, num_samples=30, seed=1):
        b = aabb(valid(world))
        assert 0.5 - 1e-6 <= b[2] and b[5] <= 2.5 + 1e-6
    b = aabb(valid(baselines.centroid_box(task)[0]))
    assert b[2] == pytest.approx(0.5 + 0.5 * (2.0 - h), abs=1e-5)   # middle of the admissible bottoms
    f = aabb(valid(baselines.frontier_box(task)[0]))
    assert f[2] == pytest.approx(b[2], abs=1e-6)


def test_uniform_draws_in_the_hidden_polygon():
    hidden = [[2.5, 0.5], [4.0, 0.5], [4.0, 2.0], [2.5, 2.0]]
    task = make_task(hidden_polygon=hidden)
    w = baselines.uniform_random(task, num_samples=200, seed=0)
    c = np.array([0.5 * (aabb(valid(x))[:2] + aabb(valid(x))[3:5]) for x in w])
    assert (c[:, 0] >= 2.5 - 1e-5).all() and (c[:, 0] <= 4.0 + 1e-5).all()
    assert (c[:, 1] >= 0.5 - 1e-5).all() and (c[:, 1] <= 2.0 + 1e-5).all()


@pytest.mark.parametrize("obj", ["bed", "tv"])
def test_no_gt_coordinate_enters_any_baseline(obj):
    """Planted GT box far from every draw: moving or resizing it leaves every baseline bit-identical."""
    near = make_task(object=obj)
    far = make_task(object=obj, gt_boxes=[[500.0, -400.0, 30.0, 503.0, -399.0, 37.0]])
    assert near.gt_boxes[0, 0] != far.gt_boxes[0, 0]
    for fn, kw in [(baselines.uniform_random, dict(num_samples=50, seed=7)), (baselines.centroid_box, {}),
                   (baselines.frontier_box, {}), (baselines.no_generation, {}),
                   (baselines.object_everywhere, dict(spacing=0.5))]:
        a, b = fn(near, **kw), fn(far, **kw)
        assert a.tobytes() == b.tobytes(), fn.__name__
        pts = valid(b[0]) if b.shape[1] > 1 else b[0, :0]
        if len(pts):
            assert np.abs(pts[:, 0]).max() < 100                     # nowhere near the planted box
    # the explicitly leaky options do depend on it (so the test above can fail)
    assert not np.array_equal(baselines.centroid_box(near, size="gt_leaky"), baselines.centroid_box(far, size="gt_leaky"))
    assert not np.array_equal(baselines.uniform_random(near, num_samples=5, height="gt_leaky"),
                              baselines.uniform_random(far, num_samples=5, height="gt_leaky"))


def test_class_sizes_are_the_synthdoor_range_midpoints():
    from mdjax.synthdoor.layout import SIZES

    for name, ((w0, w1), (d0, d1), (h0, h1)) in SIZES.items():
        sx, sy, sz = baselines.CLASS_SIZES[name]
        assert sx * sy == pytest.approx(0.25 * (w0 + w1) * (d0 + d1)) and sx == sy
        assert sz == pytest.approx(0.5 * (h0 + h1))


def test_pool_seeds_is_one_sample():
    task = make_task()
    a = baselines.uniform_random(task, num_samples=4, seed=0)
    b = baselines.uniform_random(task, num_samples=6, seed=1)
    p = baselines.pool_seeds([a, b])
    assert p.shape[0] == 10
    np.testing.assert_array_equal(p[:4, : a.shape[1]], a)


def test_centroid_box():
    task = make_task()
    b = aabb(valid(baselines.centroid_box(task)[0]))
    np.testing.assert_allclose(0.5 * (b[:2] + b[3:5]), task.search_volume.centroid[:2], atol=1e-5)
    bv = aabb(valid(baselines.centroid_box(task, height="volume")[0]))
    assert 0.5 * (bv[2] + bv[5]) == pytest.approx(1.25, abs=1e-5)
    assert b[2] == pytest.approx(0.0, abs=1e-6)                  # floor-standing class: on the floor
    assert baselines.centroid_box(task, num_samples=4).shape[0] == 4


def test_frontier_box_touches_the_doorway_edge():
    task = make_task()                   # start (2, −1): the closest edge is y = 0, x in [0, 4]
    b = aabb(valid(baselines.frontier_box(task)[0]))
    assert b[1] == pytest.approx(0.0, abs=1e-6)                  # touches the edge from inside
    assert 0.5 * (b[0] + b[3]) == pytest.approx(2.0, abs=1e-5)   # at the closest point
    np.testing.assert_allclose(b[3:] - b[:3], baselines.CLASS_SIZES["bed"], atol=1e-5)
    # An explicit doorway near the left edge (from (−1, 2) to (0, 0)).
    q, n = baselines.frontier_point(task.search_volume.polygon, [-2.0, 0.0])
    assert n @ (np.array([2.0, 2.0]) - q) > 0                     # normal points inward
    b2 = aabb(valid(baselines.frontier_box(task, doorway=[-2.0, 0.0])[0]))
    c2 = np.array([0.5 * (b2[0] + b2[3]), 0.5 * (b2[1] + b2[4])])
    assert Delaunay(np.array(POLY, float)).find_simplex(c2) >= 0


def test_object_and_everything_everywhere_fill_the_volume():
    task = make_task()
    w = baselines.object_everywhere(task, spacing=0.25)[0]
    pts = valid(w)
    assert (pts[:, 3] == task.label).all()
    vol = task.search_volume
    inside = estimators.p_det_reg(w[None], "bed", vol).value
    assert inside == 1.0
    tri = Delaunay(np.array(POLY, float))
    assert (tri.find_simplex(pts[:, :2]) >= 0).all() and (pts[:, 2] >= 0).all() and (pts[:, 2] <= 2.5).all()
    np.testing.assert_allclose(aabb(pts), [-1, 0, 0, 5, 4, 2.5], atol=0.3)
    # GT box inside the volume -> the queried label is detected in the GT box.
    assert estimators.p_det_reg(w[None], "bed", GT).value == 1.0

    e = baselines.everything_everywhere(task, spacing=0.5)[0]
    labels = set(valid(e)[:, 3].astype(int).tolist())
    assert labels == set(range(1, 11))
    out = estimators.semantic_kl(e[None, None], ["bedroom"], np.eye(10)[:1])
    assert out["d_sem"] == pytest.approx(out["d_sem_uniform"], rel=1e-6)   # every class: the uniform prior


def test_gt_oracle_box_and_cloud(tmp_path):
    task = make_task()
    w = baselines.gt_oracle(task)[0]
    np.testing.assert_allclose(aabb(valid(w)), GT, atol=1e-6)
    assert estimators.p_det_reg(w[None], "bed", GT).value == 1.0
    # With a GT cloud that contains the target class, the oracle is the cloud itself.
    cloud = np.array([[1.5, 1.5, 0.4, 1], [3, 3, 0, 11], [0, 0, 1, 0]], np.float32)
    np.save(tmp_path / "gt.npy", cloud)
    obj = {"task_id": "t", "room": "bedroom", "object": "bed", "gt_boxes": [GT], "gt_points": "gt.npy"}
    t2 = parse_task(obj, base_dir=tmp_path)
    np.testing.assert_array_equal(valid(baselines.gt_oracle(t2)[0]), cloud)
    # Without target points in the cloud the box is added.
    np.save(tmp_path / "gt.npy", cloud[1:])
    t3 = parse_task(obj, base_dir=tmp_path)
    w3 = valid(baselines.gt_oracle(t3)[0])
    assert (w3[:, 3] == 1).sum() > 8 and len(w3) > 2


def test_same_metric_path_for_every_baseline():
    task = make_task()
    vol = task.search_volume
    for fn, kw in [(baselines.uniform_random, dict(num_samples=5)), (baselines.centroid_box, {}),
                   (baselines.frontier_box, {}), (baselines.object_everywhere, dict(spacing=0.5)),
                   (baselines.gt_oracle, {}), (baselines.no_generation, {})]:
        w = fn(task, **kw)
        assert w.ndim == 3 and w.shape[-1] == 4 and w.dtype == np.float32
        e = estimators.p_det_reg(w, task.label, vol)
        assert 0.0 <= e.value <= 1.0
    padded = baselines.centroid_box(task, num_points=5000)
    assert padded.shape == (1, 5000, 4)


@pytest.mark.parametrize("call, field", [
    (lambda t: baselines.uniform_random(make_task(search_volume=None)), "task 't'.search_volume"),
    (lambda t: baselines.frontier_box(make_task(start=None)), "task 't'.start"),
    (lambda t: baselines.uniform_random(t, num_samples=0), "num_samples"),
    (lambda t: baselines.uniform_random(t, seed=-1), "seed"),
    (lambda t: baselines.centroid_box(t, height="floor"), "height"),
    (lambda t: baselines.centroid_box(t, spacing=0.0), "spacing"),
    (lambda t: baselines.centroid_box(t, size="gt"), "size"),
    (lambda t: baselines.centroid_box(t, size=(1.0, 0.0, 1.0)), "size"),
    (lambda t: baselines.uniform_random(t, height="gt"), "height"),
    (lambda t: baselines.centroid_box(t, num_points=3), "num_points"),
    (lambda t: baselines.frontier_box(t, doorway=[np.nan, 0]), "doorway"),
    (lambda t: baselines.gt_oracle({"task_id": "x"}), "task"),
    (lambda t: baselines.render_box([1, 0, 0, 0, 1, 1], 1), r"box\[0\]"),
])
def test_bad_input_names_the_field(call, field):
    with pytest.raises(ValueError, match=rf"^{field}"):
        call(make_task())
