"""Off-screen rendering: PNG snapshots, projections, movies, lazy import, CLI."""

import importlib
import subprocess
import sys

import numpy as np
import pytest

from granular import render as gr
from granular.errors import GranularError

pv = pytest.importorskip("pyvista", reason="pyvista (granular-edmd[render]) not installed")

R = 0.05
# three spheres of two species, well apart, resting above the base
POS = np.array([[0.0, 0.0, 0.010], [0.025, 0.0, 0.008], [-0.02, 0.02, 0.012]])
RAD = np.array([0.008, 0.006, 0.006])
SPECIES = np.array([0, 1, 1])


def _chroma(rgb):
    rgb = np.asarray(rgb, dtype=float)
    return rgb / np.maximum(rgb.sum(axis=-1, keepdims=True), 1e-9)


def _closest_species(pixel, colors):
    """Index of the species colour whose chromaticity is nearest the pixel's."""
    d = [np.linalg.norm(_chroma(pixel) - _chroma(np.asarray(c) * 255)) for c in colors]
    return int(np.argmin(d)), float(min(d))


@pytest.fixture(scope="module")
def top_render(tmp_path_factory):
    path = tmp_path_factory.mktemp("png") / "top.png"
    r = gr.Renderer(R, 0.03, size=(320, 240), camera="top", antialias=None, show_text=False)
    img = r.render(POS, RAD, SPECIES, base_height=0.001, path=path)
    centres = r.project(POS)
    colors = r.species_colors
    r.close()
    return img, path, centres, colors


def test_png_size_and_not_blank(top_render):
    img, path, _, _ = top_render
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert img.reshape(-1, 3).std(axis=0).max() > 10  # not a blank image
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.size == (320, 240)
        assert np.array_equal(np.asarray(im.convert("RGB")), img)


def test_both_species_colours_present(top_render):
    img, _, _, colors = top_render
    px = img.reshape(-1, 3).astype(float)
    bright = px[px.sum(axis=1) > 60]
    for s in (0, 1):
        target = _chroma(np.asarray(colors[s]) * 255)
        near = np.linalg.norm(_chroma(bright) - target, axis=1) < 0.05
        assert near.sum() > 50, f"species {s} colour not found among the pixels"


def test_sphere_at_projected_centre(top_render):
    img, _, centres, colors = top_render
    H, W = img.shape[:2]
    # top view with parallel projection: x to the right, y up, centre in the middle
    assert abs(centres[0][0] - (W - 1) / 2) < 2 and abs(centres[0][1] - (H - 1) / 2) < 2
    assert centres[1][0] > centres[0][0] + 10  # +x is to the right
    assert centres[2][1] < centres[0][1] - 10  # +y is up
    for (c, r), s in zip(centres, SPECIES):
        pixel = img[int(round(r)), int(round(c))]
        idx, dist = _closest_species(pixel, colors)
        # shading and the specular highlight desaturate a little; the base is grey
        assert idx == s and dist < 0.15, (pixel, s)
        assert np.linalg.norm(_chroma(pixel) - 1 / 3) > 0.15, (pixel, "grey, not a sphere")


@pytest.mark.parametrize("camera", ["oblique", "side", "cutaway"])
def test_cameras_and_speed_colouring(camera):
    rng = np.random.default_rng(1)
    vel = rng.normal(size=(3, 3))
    img = gr.render_snapshot(POS, RAD, SPECIES, container_radius=R, height=0.03, velocities=vel,
                             camera=camera, color_by="speed", size=(200, 160), time=0.1,
                             base_phase=0.3)
    assert img.shape == (160, 200, 3)
    assert img.reshape(-1, 3).std(axis=0).max() > 10


def test_cutaway_hides_front_spheres():
    r = gr.Renderer(R, 0.03, size=(160, 120), camera="top", cutaway=True, antialias=None,
                    show_text=False, container_style="outline", show_base=False)
    img = r.render(POS, RAD, SPECIES)
    (c, row), = r.project(POS[2:3])  # sphere 2 has y > 0: hidden
    assert _closest_species(img[int(round(row)), int(round(c))], r.species_colors)[1] > 0.1 or \
        img[int(round(row)), int(round(c))].min() > 200
    r.close()


def test_box_container_outline():
    pos = np.random.default_rng(0).random((20, 3)) * 0.1
    img = gr.render_snapshot(pos, 0.004, np.arange(20) % 2, box=(0.1, 0.1, 0.1), size=(160, 120))
    assert img.shape == (120, 160, 3) and img.std() > 5


def test_validation_errors():
    with pytest.raises(GranularError):
        gr.Renderer()
    with pytest.raises(GranularError):
        gr.Renderer(R, camera="fisheye")
    r = gr.Renderer(R, 0.03, color_by="speed", size=(64, 64))
    with pytest.raises(GranularError, match="velocities"):
        r.render(POS, RAD, SPECIES)
    r.close()


def _frames(n=6, size=(96, 64)):
    r = gr.Renderer(R, 0.03, size=size, antialias=None)
    out = []
    for k in range(n):
        p = POS.copy()
        p[:, 2] += 0.002 * k
        out.append(r.render(p, RAD, SPECIES, base_height=0.001 * np.sin(k), time=0.01 * k,
                            base_phase=0.1 * k))
    r.close()
    return out


def test_mp4_frames_and_fps(tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    frames = _frames(6)
    path = tmp_path / "m.mp4"
    assert gr.write_movie(frames, path, fps=12, progress=False) == 6
    reader = imageio.get_reader(str(path))
    meta = reader.get_meta_data()
    count = sum(1 for _ in reader)
    reader.close()
    assert count == 6
    assert meta["fps"] == pytest.approx(12, rel=1e-3)
    assert meta["duration"] == pytest.approx(6 / 12, abs=0.05)
    assert tuple(meta["size"]) == (96, 64)


def test_gif_frames_and_duration(tmp_path):
    from PIL import Image

    frames = _frames(5)
    path = tmp_path / "m.gif"
    with gr.MovieWriter(path, fps=10) as w:
        for f in frames:
            w.append(f)
    with Image.open(path) as im:
        assert im.n_frames == 5
        assert im.size == (96, 64)
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
    assert sum(durations) == pytest.approx(500, abs=5)


def _run_file(path, T=4, N=3):
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "granular-run"
        f.attrs["format_version"] = 1
        sc = f.create_group("scene")
        sc.attrs["toml"] = (
            "[container]\nkind = \"cylinder\"\nradius = 0.05\n\n"
            "[base]\nkind = \"sawtooth\"\namplitude = 0.001\nfrequency = 50.0\nphase = 0.0\n"
        )
        g = f.create_group("snapshots")
        pos = np.repeat(POS[None], T, axis=0).astype(np.float32)
        pos[:, :, 2] += 0.001 * np.arange(T)[:, None]
        g["time"] = 0.01 * np.arange(T)
        g["positions"] = pos
        g["velocities"] = np.ones((T, N, 3), np.float32)
        g["species"] = SPECIES.astype(np.int32)
        g["radii"] = RAD
        g["base_height"] = 0.001 * np.sin(np.arange(T))
    return path


def test_snapshots_reader(tmp_path):
    with gr.read_snapshots(_run_file(tmp_path / "run.h5")) as s:
        assert len(s) == 4 and s.n_particles == 3
        assert s.container == {"radius": 0.05}
        fr = s.frame(-1)
        assert fr["positions"].shape == (3, 3)
        assert fr["base_phase"] == pytest.approx((50.0 * 0.03) % 1.0)


def test_cli_movie_and_frame(tmp_path):
    from granular import render_cli

    run = _run_file(tmp_path / "run.h5")
    movie = tmp_path / "out.gif"
    assert render_cli.main([str(run), "--movie", str(movie), "--fps", "8", "--size", "96x64",
                            "--no-progress"]) == 0
    from PIL import Image

    with Image.open(movie) as im:
        assert im.n_frames == 4
    png = tmp_path / "snap.png"
    assert render_cli.main([str(run), "--frame", "2", "-o", str(png), "--size", "120x90",
                            "--color-by", "speed"]) == 0
    with Image.open(png) as im:
        assert im.size == (120, 90)
    # the sub-command registers on a foreign parser too
    import argparse

    top = argparse.ArgumentParser(prog="granular")
    render_cli.add_parser(top.add_subparsers(dest="command"))
    args = top.parse_args(["render", str(run), "--frame", "0", "-o", str(tmp_path / "a.png")])
    assert args.func(args) == 0


def test_capture_with_fake_simulation(tmp_path):
    class FakeSim:
        class scene:
            class container:
                radius = R

            class base:
                frequency = 50.0
                phase = 0.25

        def __init__(self):
            self.time = 0.0
            self.positions = POS.copy()
            self.velocities = np.zeros((3, 3))
            self.radii = RAD
            self.species = SPECIES.astype(np.int32)
            self.base_height = 0.0
            self.runs = []

        def run(self, time=None, **kw):
            self.runs.append(time)
            self.time += time
            self.positions[:, 2] += 0.001

    sim = FakeSim()
    path = tmp_path / "cap.gif"
    assert gr.capture(sim, path, interval=0.005, frames=4, fps=20, size=(96, 64),
                      progress=False) == 4
    assert sim.runs == [0.005] * 3
    assert sim.time == pytest.approx(0.015)


def test_lazy_import_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyvista", None)
    mod = importlib.reload(gr)  # the module itself imports without pyvista
    try:
        with pytest.raises(mod.RenderUnavailableError) as info:
            mod.render_snapshot(POS, RAD, SPECIES, container_radius=R)
        err = info.value
        assert isinstance(err, GranularError) and isinstance(err, ImportError)
        assert "pip install granular-edmd[render]" in str(err)
    finally:
        monkeypatch.undo()
        importlib.reload(gr)


def test_import_without_pyvista_subprocess():
    code = ("import sys; sys.modules['pyvista'] = None\n"
            "import granular.render as r\n"
            "try:\n    r.Renderer(0.05, 0.1).render([[0, 0, 0.01]], 0.005, [0])\n"
            "except r.RenderUnavailableError as e:\n    print('OK', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("OK") and "granular-edmd[render]" in out.stdout
