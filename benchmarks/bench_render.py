"""Frames per second of granular.render for N spheres (default 1000 at 800x600).

    python benchmarks/bench_render.py [--n 1000] [--frames 60] [--size 800x600]
                                      [--antialias fxaa|ssaa|msaa|none] [--color-by species|speed]

Prints one JSON object: {"frames", "seconds", "fps", "n", "size", ...}.  The
renderer (plotter, glyph pipeline, container) is built and warmed up once,
then every timed frame moves all the spheres (new positions and speeds
updated in place) and re-renders, reading the image back as a numpy array.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from granular.render import Renderer  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--antialias", default="fxaa", choices=("fxaa", "ssaa", "msaa", "none"))
    ap.add_argument("--color-by", default="species", choices=("species", "speed"))
    ap.add_argument("--camera", default="oblique")
    ap.add_argument("--sphere-resolution", type=int, default=16)
    a = ap.parse_args(argv)
    w, h = (int(s) for s in a.size.lower().split("x"))
    rng = np.random.default_rng(0)
    R, d = 0.0725, 5e-3
    n = a.n
    radii = np.where(np.arange(n) < n * 2 // 3, d / 2, 0.8 * d / 2)
    species = (np.arange(n) >= n * 2 // 3).astype(int)

    def state():
        rr = R * np.sqrt(rng.random(n)) * 0.95
        th = rng.random(n) * 2 * np.pi
        z = rng.random(n) * 0.06 + d
        return np.column_stack([rr * np.cos(th), rr * np.sin(th), z]), rng.normal(0, 0.3, (n, 3))

    r = Renderer(R, 0.08, size=(w, h), antialias=None if a.antialias == "none" else a.antialias,
                 color_by=a.color_by, camera=a.camera, sphere_resolution=a.sphere_resolution,
                 speed_range=(0, 1))
    pos, vel = state()
    t0 = time.perf_counter()
    img = r.render(pos, radii, species, vel, 0.0, 0.0, 0.0)  # build + first frame
    first = time.perf_counter() - t0
    assert img.shape == (h, w, 3)
    states = [state() for _ in range(a.frames)]
    t0 = time.perf_counter()
    for k, (pos, vel) in enumerate(states):
        r.render(pos, radii, species, vel, 1e-3 * np.sin(k), 0.01 * k, (0.5 * k) % 1.0)
    sec = time.perf_counter() - t0
    r.close()
    print(json.dumps({"frames": a.frames, "seconds": round(sec, 4), "fps": round(a.frames / sec, 2),
                      "n": n, "size": [w, h], "antialias": a.antialias, "color_by": a.color_by,
                      "sphere_resolution": a.sphere_resolution, "first_frame_seconds": round(first, 3)}))


if __name__ == "__main__":
    main()
