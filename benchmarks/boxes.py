"""Capsule-box signed distance: ns per pair, jaxdmp against coal, in one process; and a
point cloud of 1e5 points per control step (issue 21).

Run: `python -m benchmarks.boxes [--quick]`. All pairs of links (B, 7) x oriented boxes
(B, 16), B = 1024, float32, jitted (`jaxdmp.boxes.capsule_box_separation` with witnesses),
compile time apart; coal 3 (`coal.distance`, C++ GJK/EPA, float64) called per pair from Python
on 2000 of the pairs (its per-call Python overhead included: that is how a Python user calls
it), and the largest difference on the pairs apart (coal's penetration depth is a translation
depth, jaxdmp's the deepest axis point's: compared only for their sign).
"""

from __future__ import annotations

import functools
import json
import sys
import time

import jax
import numpy as np

import jaxdmp
from benchmarks import timing
from jaxdmp import boxes, geometry
from jaxdmp.monitor import _monitor


def scene(B=1024, L=7, O=16, seed=0, dtype=np.float32):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (B, L, 3)).astype(dtype)
    b = (a + rng.normal(0, 0.2, (B, L, 3))).astype(dtype)
    r = np.full((B, L), 0.05, dtype)
    c = rng.uniform(-1, 1, (B, O, 3)).astype(dtype)
    q, _ = np.linalg.qr(rng.normal(size=(B, O, 3, 3)))
    rot = (q * np.sign(np.linalg.det(q))[..., None, None]).astype(dtype)
    h = rng.uniform(0.02, 0.3, (B, O, 3)).astype(dtype)
    return a, b, r, c, rot, h


def _coal_pair(coal, a, b, r, c, rot, h):
    from benchmarks.scaling import _coal_shape  # a capsule (or sphere) as coal places it

    shape, tf = _coal_shape(coal, a, b, r)
    box_tf = coal.Transform3s()
    box_tf.setTranslation(np.asarray(c, np.float64))
    box_tf.setRotation(np.asarray(rot, np.float64))
    return shape, tf, coal.Box(*(2.0 * np.asarray(h, np.float64))), box_tf


def main(quick: bool = False) -> dict:
    B = 64 if quick else 1024
    a, b, r, c, rot, h = scene(B)
    L, O = a.shape[1], c.shape[1]
    caps = jaxdmp.Capsule(a[:, :, None], b[:, :, None], r[:, :, None])
    bx = boxes.Box(c[:, None], rot[:, None], h[:, None])

    fn = jax.jit(boxes.capsule_box_separation)  # the public call, jitted at the top
    t = timing.compile_and_time(fn, caps, bx, repeats=10 if quick else 20)
    n_pairs = B * L * O
    got = np.asarray(boxes.capsule_box_separation(caps, bx).distance)
    rows = [{"impl": "jaxdmp (jit, float32, all pairs)", "ms": 1e3 * t["median_s"],
             "ns_per_pair": 1e9 * t["median_s"] / n_pairs, "compile_s": t["compile_s"]}]
    out = {"pairs": n_pairs, "rows": rows}
    try:
        import coal
    except ImportError:
        out["coal"] = "not installed"
        return out
    rng = np.random.default_rng(1)
    k = 200 if quick else 2000
    idx = [tuple(rng.integers(0, n) for n in (B, L, O)) for _ in range(k)]
    shapes = [_coal_pair(coal, a[i, j], b[i, j], r[i, j], c[i, o], rot[i, o], h[i, o])
              for i, j, o in idx]
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    res = coal.DistanceResult()

    def one(s1, t1, s2, t2):  # a DistanceResult keeps the minimum over calls: clear it
        res.clear()
        return coal.distance(s1, t1, s2, t2, req, res)

    t0 = time.perf_counter()
    ref = np.array([one(*s) for s in shapes])
    per = (time.perf_counter() - t0) / k
    ours = np.array([got[i, j, o] for i, j, o in idx])
    apart = ref > 0
    rows.append({"impl": "coal 3 coal.distance (per pair, float64)", "ms": 1e3 * per * n_pairs,
                 "ns_per_pair": 1e9 * per, "compile_s": 0.0})
    out.update({"coal pairs": k, "max |d - coal| apart (float32) m":
                float(np.max(np.abs(ours[apart] - ref[apart]))),
                "sign agreement": float(np.mean((ours < 0) == (ref < 0))),
                "speed-up vs coal": per / (t["median_s"] / n_pairs)})
    out["point cloud"] = point_cloud(quick, coal)
    out["ellipsoids"] = ellipsoids(coal, quick)
    out["mixed sets"] = mixed_sets(quick)
    return out


def mixed_sets(quick: bool) -> dict:
    """The controller's cost with mixed obstacle sets: a jitted Gen3 rollout (the default
    safety layer) of B scenes x 20 steps with 16 spheres, 16 spheres + 4 boxes, 4 boxes
    alone (the same spheres masked out), 16 spheres + 2 ellipsoids, and all three kinds,
    us per arm-step, compile apart."""
    import dataclasses

    from benchmarks.rollouts import arm_scene

    n, steps = (64, 10) if quick else (1024, 20)
    arm, sc, goal = arm_scene(jaxdmp, n, 16)
    rng = np.random.default_rng(3)
    mid = 0.5 * (np.asarray(arm.kinematics(np.asarray(sc.start)[:, 0]).ee_pose[..., :3, 3])
                 + np.asarray(goal)[:, 0])
    centre = (mid[:, None] + rng.uniform(-0.35, 0.35, (n, 4, 3))).astype(np.float32)
    half = rng.uniform(0.02, 0.15, (n, 4, 3)).astype(np.float32)
    q, _ = np.linalg.qr(rng.normal(size=(n, 4, 3, 3)))
    rot = (q * np.sign(np.linalg.det(q))[..., None, None]).astype(np.float32)
    with_boxes = dataclasses.replace(sc.obstacles, boxes=boxes.Box(centre, rot, half),
                                     box_mask=np.ones((n, 4), bool))
    from jaxdmp import superquadrics

    semi = rng.uniform(0.03, 0.12, (n, 2, 3)).astype(np.float32)
    ell = superquadrics.Superquadric(centre[:, :2] + np.float32(0.05), rot[:, :2], semi,
                                     np.ones((n, 2, 2), np.float32))
    sq_block = dict(superquadrics=ell, superquadric_mask=np.ones((n, 2), bool))
    sets = {"16 spheres": sc.obstacles, "16 spheres + 4 boxes": with_boxes,
            "4 boxes (spheres masked out)": dataclasses.replace(
                with_boxes, mask=np.zeros((n, 16), bool)),
            "16 spheres + 2 ellipsoids": dataclasses.replace(sc.obstacles, **sq_block),
            "16 spheres + 4 boxes + 2 ellipsoids": dataclasses.replace(with_boxes,
                                                                        **sq_block)}
    dmp, gains = jaxdmp.dmp_params(dtype=np.float32), jaxdmp.gains(dtype=np.float32)
    rows = []
    for name, obs in sets.items():
        scn = dataclasses.replace(sc, obstacles=obs)
        fn = jax.jit(lambda s: jaxdmp.rollout(dmp, gains, s, steps, 0.01, arm=arm).q)
        t = timing.compile_and_time(fn, scn, repeats=3 if quick else 5, min_time=0.0)
        rows.append({"obstacles": name, "ms": 1e3 * t["median_s"],
                     "us_per_arm_step": 1e6 * t["median_s"] / (n * steps),
                     "compile_s": t["compile_s"]})
    return {"arms": n, "steps": steps, "rows": rows}


def ellipsoids(coal, quick: bool) -> dict:
    """Capsule-ellipsoid signed distance (`jaxdmp.superquadrics`, its fixed 36-iteration
    search, float32, jitted, all pairs (B, 7) x (B, 16), B = 128) against coal's GJK / EPA
    (`coal.Ellipsoid`, per pair from Python, float64), the largest difference apart; and one
    rounded box (exponents 0.3) for the cost of a general superquadric."""
    from benchmarks.scaling import _coal_shape
    from jaxdmp import superquadrics

    B = 16 if quick else 128
    a, b, r, c, rot, h = scene(B, seed=3)
    L, O = a.shape[1], c.shape[1]
    caps = jaxdmp.Capsule(a[:, :, None], b[:, :, None], r[:, :, None])
    rows, out = [], {"pairs": B * L * O}
    fn = jax.jit(superquadrics.capsule_superquadric_separation)
    for name, e in (("ellipsoid", 1.0), ("rounded box e = 0.3", 0.3)):
        sq = superquadrics.Superquadric(c[:, None], rot[:, None], h[:, None],
                                        np.full((B, 1, O, 2), e, np.float32))
        t = timing.compile_and_time(fn, caps, sq, repeats=3 if quick else 5)
        rows.append({"impl": f"jaxdmp {name} (jit, float32, all pairs)",
                     "ms": 1e3 * t["median_s"], "ns_per_pair": 1e9 * t["median_s"] / (B * L * O),
                     "compile_s": t["compile_s"]})
        if e == 1.0:
            got = np.asarray(fn(caps, sq).distance)
            # The obstacles' float32 solve (`solids.ITERATIONS`: 12 golden steps a level),
            # what the monitor and the controller run for a link's nearest superquadric.
            from jaxdmp import solids

            obstacle = jax.jit(lambda caps, sq, k=solids.SUPERQUADRIC: solids._call(
                k.separation, k, caps.a, caps.b, caps.radius, sq, False).distance)
            t = timing.compile_and_time(obstacle, caps, sq, repeats=3 if quick else 5)
            rows.append({"impl": "jaxdmp ellipsoid, the obstacles' solve (12 steps, float32)",
                         "ms": 1e3 * t["median_s"],
                         "ns_per_pair": 1e9 * t["median_s"] / (B * L * O),
                         "compile_s": t["compile_s"]})
    rng = np.random.default_rng(4)
    k = 200 if quick else 2000
    idx = [tuple(rng.integers(0, n) for n in (B, L, O)) for _ in range(k)]
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    res = coal.DistanceResult()

    def one(i, j, o):
        shape, tf = _coal_shape(coal, a[i, j], b[i, j], r[i, j])
        etf = coal.Transform3s()
        etf.setTranslation(np.asarray(c[i, o], np.float64))
        etf.setRotation(np.asarray(rot[i, o], np.float64))
        return shape, tf, coal.Ellipsoid(*np.asarray(h[i, o], np.float64)), etf

    pairs = [one(*p) for p in idx]
    t0 = time.perf_counter()
    ref = []
    for p in pairs:
        res.clear()
        ref.append(coal.distance(*p, req, res))
    per = (time.perf_counter() - t0) / k
    ref = np.array(ref)
    ours = np.array([got[i, j, o] for i, j, o in idx])
    apart = ref > 0
    rows.append({"impl": "coal 3 coal.distance Ellipsoid (per pair, float64)",
                 "ms": 1e3 * per * B * L * O, "ns_per_pair": 1e9 * per, "compile_s": 0.0})
    out.update({"rows": rows, "coal pairs": k,
                "max |d - coal| apart (float32) m": float(np.max(np.abs(ours[apart] - ref[apart]))),
                "sign agreement": float(np.mean((ours < 0) == (ref < 0)))})
    return out


def _segment_point_distances(a, b, r, pts):
    """Brute-force NumPy peer (float64): every link's exact distance to its nearest point,
    (L,) link capsules against (N, 3) points, vectorised over the (L, N) pairs."""
    a, b, pts = (np.asarray(v, np.float64) for v in (a, b, pts))
    d = b - a
    w = pts[None] - a[:, None]  # (L, N, 3)
    t = np.clip(np.einsum("lnk,lk->ln", w, d) / np.maximum(np.sum(d * d, -1), 1e-30)[:, None],
                0.0, 1.0)
    gap = w - t[..., None] * d[:, None]
    return np.sqrt(np.min(np.einsum("lnk,lnk->ln", gap, gap), axis=1)) - np.asarray(r)


def _coal_octree_step(coal, a, b, r, pts, resolution):
    """coal's octree peer: the cloud as a `coal.OcTree` of `resolution` cells (built once,
    seconds returned apart) and a step's distances, one `coal.distance` per link capsule
    from Python (to the occupied cells' boxes: up to one cell diagonal, resolution *
    sqrt(3), below the points' distance)."""
    from benchmarks.scaling import _coal_shape

    t0 = time.perf_counter()
    tree = coal.makeOctree(np.asarray(pts, np.float64), resolution)
    build = time.perf_counter() - t0
    shapes = [_coal_shape(coal, a[i], b[i], r[i]) for i in range(len(r))]
    req, res, eye = coal.DistanceRequest(), coal.DistanceResult(), coal.Transform3s()

    def step():
        out = []
        for shape, tf in shapes:
            res.clear()
            out.append(coal.distance(shape, tf, tree, eye, req, res))
        return np.asarray(out)

    return build, step


def point_cloud(quick: bool, coal=None) -> dict:
    """One Gen3 (8 link capsules) against N = 1e5 points of a tabletop scene's surfaces: the
    exact nearest point per link
    (every point a zero-radius sphere), the voxel reduction (2 cm, one camera frame), and the
    links against its spheres; jitted, median ms. Peers in the same run: the same exact
    distances by brute force in NumPy, and coal's octree (1 cm cells) with one
    `coal.distance` per link."""
    from jaxdmp import point_clouds

    n = 10_000 if quick else 100_000
    rng = np.random.default_rng(2)
    # Surfaces, as a depth camera sees them: a 0.7 x 1 m table top and a box's top and side.
    k = n // 4
    pts = np.concatenate([
        np.column_stack([rng.uniform(0.2, 0.9, n - 2 * k), rng.uniform(-0.5, 0.5, n - 2 * k),
                         np.full(n - 2 * k, 0.1)]),
        np.column_stack([rng.uniform(0.4, 0.6, k), rng.uniform(-0.1, 0.1, k),
                         np.full(k, 0.3)]),
        np.column_stack([np.full(k, 0.4), rng.uniform(-0.1, 0.1, k),
                         rng.uniform(0.1, 0.3, k)])]).astype(np.float32)
    arm = jaxdmp.kinova_gen3_arm()
    links = arm.kinematics(np.array([0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0], np.float32)).capsules
    direct = point_clouds.point_obstacles(pts)  # zero-radius spheres (spheres=True)
    # The library's path for sphere sets (what `jaxdmp.nearest` takes for concrete spheres,
    # and the Monitor / Controller for `point_obstacles`): point-segment selection, the
    # chunked argmin over the 1e5 points, the winners' exact separations.
    near = jax.jit(lambda c, o: geometry.nearest_kernel(c, o.capsules, o.mask, True)
                   .separation.distance)
    t_direct = timing.compile_and_time(near, links, direct, repeats=10 if quick else 30)
    # One control step's monitoring: the Gen3's FK and every link's nearest point.
    step = jax.jit(functools.partial(_monitor, arm,
                                     config=jaxdmp.MonitorConfig(self_collision=False)))
    q = np.array([[0.0, 0.5, 0.0, 1.5, 0.0, 0.8, 0.0]], np.float32)
    t_step = timing.compile_and_time(lambda q, o: step(q, o, None).clearance, q, direct,
                                     repeats=10 if quick else 30)
    reduce = jax.jit(lambda p: point_clouds._voxel_spheres(
        p, jax.numpy.ones(p.shape[0], bool), jax.numpy.float32(0.02), 4096))
    t_reduce = timing.compile_and_time(reduce, pts, repeats=5 if quick else 10)
    spheres = point_clouds.voxel_spheres(pts, 0.02, 4096).obstacles
    t_spheres = timing.compile_and_time(near, links, spheres, repeats=10 if quick else 30)
    out = {"points": n, "nearest point per link, direct ms": 1e3 * t_direct["median_s"],
            "monitor step (FK + nearest point per link) ms": 1e3 * t_step["median_s"],
            "voxel reduction (2 cm, capacity 4096) ms": 1e3 * t_reduce["median_s"],
            "links against the voxel spheres ms": 1e3 * t_spheres["median_s"],
            "goal (direct) ms": 2.0}
    a, b, r = (np.asarray(v) for v in (links.a, links.b, links.radius))
    ours = np.asarray(near(links, direct))
    brute = _segment_point_distances(a, b, r, pts)
    t_brute = timing.timed_calls(lambda: _segment_point_distances(a, b, r, pts),
                                 repeats=3 if quick else 10)
    out.update({"NumPy brute force (float64) ms": 1e3 * float(np.median(t_brute)),
                "max |ours - brute force| m": float(np.max(np.abs(ours - brute)))})
    if coal is not None:
        build, step = _coal_octree_step(coal, a, b, r, pts, 0.01)
        t_coal = timing.timed_calls(step, repeats=5 if quick else 20)
        out.update({"coal octree (1 cm) per step ms": 1e3 * float(np.median(t_coal)),
                    "coal octree build s": build,
                    "max |coal octree - brute force| m": float(np.max(np.abs(step() - brute)))})
    return out


if __name__ == "__main__":
    print(json.dumps(main("--quick" in sys.argv), indent=1))
