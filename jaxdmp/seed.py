"""The seed paper's published numbers (Hoffmann et al., Table I and Sec. V.A), under our names,
for the comparisons of the demo, the benchmarks and the experiments."""

from __future__ import annotations

__all__ = ["SEED_TABLE_I_ROWS", "SEED_TABLE_I_S", "SEED_TEXT", "seed_loop_s"]

# The seed's Table I (its C++ library on an Intel Core i5-7200U, the mean of 100 calls with one
# sphere), seconds, under our names; SEED_TABLE_I_ROWS gives the paper's row names.
SEED_TABLE_I_S = {
    "init arm and monitor": 0.00103831,
    "add a sphere": 0.00000276,
    "update pose": 0.00012871,
    "distance to obstacles": 0.00026022,
    "distance between own links": 0.00199209,
}
SEED_TABLE_I_ROWS = {
    "init arm and monitor": "Init arm and monitor",
    "add a sphere": "Init and add object",
    "update pose": "Update the arm position",
    "distance to obstacles": "Distance to obstacle",
    "distance between own links": "Distance to self links",
}
# The paper's text about its loop rate (Sec. V.A), quoted: it is not what its rows add up to
# (2.38 ms for one sphere, 12.5 ms for 40 by its linear law; see `seed_loop_s`).
SEED_TEXT = {
    "loop": "The final core loop time for the collision monitoring library is a little over "
            "4.7 milliseconds, which would give a update rate of ~200Hz",
    "40 obstacles": "This means that with 40 obstacles the software will be restricted to "
                    "~10Hz",
}


def seed_loop_s(n_obstacles: int = 1) -> float:
    """The seed's monitoring loop for `n_obstacles` spheres from its Table I rows, seconds.

    The loop (the paper's Sec. V.A: the operations that "run every loop") is update pose +
    distance to obstacles + distance to own links; the distance to obstacles was timed with one
    sphere and, by the paper's text, grows linearly in the obstacle count. So
    0.12871 + n x 0.26022 + 1.99209 ms: 2.381 ms for 1 sphere, 12.53 ms for 40.
    """
    t = SEED_TABLE_I_S
    return (t["update pose"] + n_obstacles * t["distance to obstacles"]
            + t["distance between own links"])
