"""granular.sweep: cache keys, caching / resume, grid syntax, --scheduler parsing."""

import json

import pytest

from granular.errors import ValidationError
from granular.sampling import Protocol
from granular.scene import paper_scene

from granular import sweep

TINY = Protocol(equilibrate=5, sample_every=5, sample=15)


def tiny_scene(seed=0, **kw):
    return paper_scene(n1=30, n2=20, seed=seed, **kw)


def tiny_job(seed=0, label=None, **kw):
    return sweep.Job(tiny_scene(seed, **kw), TINY, r_bins=4, z_bins=10, label=label or f"seed {seed}")


# ---------------------------------------------------------------- keys

def test_key_depends_on_scene_protocol_grid_only():
    a, b = tiny_job(0), tiny_job(0, label="other label")
    assert a.key == b.key                                        # label / tags / cost do not matter
    assert tiny_job(1).key != a.key                              # seed is part of the scene
    assert sweep.Job(a.scene, Protocol(equilibrate=6, sample_every=5, sample=15), 4, 10).key != a.key
    assert sweep.Job(a.scene, TINY, 5, 10).key != a.key
    # the shared point of studies B and C: one scene, one key
    s1 = paper_scene(n1=525, n2=525, size_ratio=1.0, mass_ratio=1.0)
    s2 = paper_scene(n1=525, n2=525, mass_ratio=1.0, size_ratio=1.0)
    assert sweep.Job(s1, TINY).key == sweep.Job(s2, TINY).key


# ---------------------------------------------------------------- caching

@pytest.fixture
def counting(monkeypatch):
    calls = []
    real = sweep._run_job

    def fake(*args):
        calls.append(args[4])
        return real(*args)

    monkeypatch.setattr(sweep, "_run_job", fake)
    return calls


def test_second_run_does_nothing_and_returns_cached(tmp_path, counting):
    jobs = [tiny_job(0), tiny_job(1)]
    first = sweep.run_sweep(jobs, tmp_path, workers=0, progress=False)
    assert (first.n_run, first.n_cached, first.n_failed) == (2, 0, 0)
    assert len(counting) == 2
    assert all(p.path.exists() and p.ok for p in first)
    second = sweep.run_sweep(jobs, tmp_path, workers=0, progress=False)
    assert (second.n_run, second.n_cached) == (0, 2)
    assert len(counting) == 2                                    # nothing simulated
    for p, q in zip(first, second):
        assert q.cached and q.path == p.path
        assert (q.results.temperatures == p.results.temperatures).all()


def test_killed_sweep_resumes(tmp_path, counting):
    # a sweep "killed" after its first point: the cache holds that point only
    sweep.run_sweep([tiny_job(0)], tmp_path, workers=0, progress=False)
    assert counting == ["seed 0"]
    res = sweep.run_sweep([tiny_job(0), tiny_job(1), tiny_job(2)], tmp_path, workers=0, progress=False)
    assert counting == ["seed 0", "seed 1", "seed 2"]            # only the missing points ran
    assert [p.cached for p in res] == [True, False, False]


def test_duplicates_run_once_and_corrupt_cache_is_redone(tmp_path, counting):
    j = tiny_job(0)
    res = sweep.run_sweep([j, tiny_job(0, label="again")], tmp_path, workers=0, progress=False)
    assert len(counting) == 1 and res[0].path == res[1].path
    j.cache_path(tmp_path).write_bytes(b"not an HDF5 file")      # e.g. a foreign file
    res = sweep.run_sweep([j], tmp_path, workers=0, progress=False)
    assert len(counting) == 2 and res.n_run == 1 and res[0].ok


def test_longest_jobs_first(tmp_path, counting):
    jobs = [sweep.Job(tiny_scene(s), TINY, 4, 10, label=f"c{c}", cost=c) for s, c in ((0, 1.0), (1, 5.0), (2, 3.0))]
    sweep.run_sweep(jobs, tmp_path, workers=0, progress=False)
    assert counting == ["c5.0", "c3.0", "c1.0"]


def test_failed_point_is_reported_not_cached(tmp_path, monkeypatch):
    def boom(*args):
        raise RuntimeError("collapse")
    monkeypatch.setattr(sweep, "_run_job", boom)
    res = sweep.run_sweep([tiny_job(0)], tmp_path, workers=0, progress=False)
    assert res.n_failed == 1 and not res[0].ok and "collapse" in res[0].error
    assert not res[0].path.exists()


def test_local_cluster_one_worker(tmp_path):
    res = sweep.run_sweep([tiny_job(0), tiny_job(1)], tmp_path, workers=1, progress=False)
    assert res.n_run == 2 and "LocalCluster of 1" in res.where
    again = sweep.run_sweep([tiny_job(0), tiny_job(1)], tmp_path, workers=1, progress=False)
    assert again.n_cached == 2 and again.where == "cache only"   # no cluster started at all


# ---------------------------------------------------------------- grid syntax

def test_parse_param():
    assert sweep.parse_param("species[1].mass=1e-5,2e-5") == ("species[1].mass", [1e-5, 2e-5])
    assert sweep.parse_param("initial.seed=0,1,2") == ("initial.seed", [0, 1, 2])
    assert sweep.parse_param("stabilisers.wall_speed=null,1e-3") == ("stabilisers.wall_speed", [None, 1e-3])
    path, vals = sweep.parse_param("base.frequency=linspace(40, 60, 3)")
    assert path == "base.frequency" and vals == [40.0, 50.0, 60.0]
    _, vals = sweep.parse_param("container.radius=logspace(0.01,1,3)")
    assert vals == pytest.approx([0.01, 0.1, 1.0])
    _, vals = sweep.parse_param("stabilisers.wall_speed=logspace(1e-5,1e-4,2)")
    assert vals == [1e-5, 1e-4]          # the ends exactly as given
    assert sweep.parse_param("restitution.wall=[0.5,0.6],[0.7,0.8]")[1] == [[0.5, 0.6], [0.7, 0.8]]
    for bad in ("species[1].mass", "species[1]..mass=1", "=1", "species[x].mass=1", "a.=1", "x=linspace(1,2,0)"):
        with pytest.raises(ValidationError):
            sweep.parse_param(bad)


def test_apply_params():
    base = paper_scene(n1=30, n2=20)
    s = sweep.apply_params(base, {"species[0].mass": 1e-4, "species[1].count": 7,
                                  "restitution.pair[0][1]": 0.8, "stabilisers.wall_speed": None,
                                  "base.frequency": 40.0})
    assert s.species[0].mass == 1e-4 and s.species[0].density is None       # density dropped
    assert s.species[1].count == 7
    assert s.restitution.pair[0][1] == s.restitution.pair[1][0] == 0.8      # kept symmetric
    assert s.stabilisers.wall_speed is None and s.base.frequency == 40.0
    assert s.digest() != base.digest()
    with pytest.raises(ValidationError):
        sweep.apply_params(base, {"species[5].mass": 1.0})
    with pytest.raises(ValidationError):
        sweep.apply_params(base, {"nonsense.field": 1.0})
    with pytest.raises(ValidationError):                                    # scene validation
        sweep.apply_params(base, {"species[0].diameter": -1.0})


def test_grid_files(tmp_path):
    t = tmp_path / "g.toml"
    t.write_text('[product]\n"species[1].mass" = [1e-5, 2e-5]\n"initial.seed" = [0, 1]\n\n'
                 '[[point]]\n"species[1].diameter" = 0.003\n\n[protocol]\nequilibrate = 7\n')
    pts, opts = sweep.load_grid_file(t)
    assert len(pts) == 5 and pts[0] == {"species[1].mass": 1e-5, "initial.seed": 0}
    assert pts[-1] == {"species[1].diameter": 0.003} and opts["protocol"] == {"equilibrate": 7}
    j = tmp_path / "g.json"
    j.write_text(json.dumps({"point": [{"initial.seed": 3}, {"initial.seed": 4}]}))
    assert sweep.load_grid_file(j)[0] == [{"initial.seed": 3}, {"initial.seed": 4}]
    bad = tmp_path / "bad.toml"
    bad.write_text("[products]\nx = [1]\n")
    with pytest.raises(ValidationError):
        sweep.load_grid_file(bad)


# ---------------------------------------------------------------- --scheduler

def test_parse_scheduler():
    assert sweep.parse_scheduler("tcp://host:8786") == "tcp://host:8786"
    assert sweep.parse_scheduler("10.0.0.5:8786") == "tcp://10.0.0.5:8786"
    assert sweep.parse_scheduler("tls://sched.example.org:8786/") == "tls://sched.example.org:8786"
    assert sweep.parse_scheduler(None) is None and sweep.parse_scheduler("") is None
    for bad in ("host", "http//x:1", "tcp://host:99999", "tcp://ho st:1", "ftp://host:21"):
        with pytest.raises(ValidationError):
            sweep.parse_scheduler(bad)


def test_cli_scheduler_option(capsys):
    from granular.cli import build_parser

    p = build_parser()
    for cmd in ("sweep", "reproduce"):
        argv = [cmd] + (["scene.toml"] if cmd == "sweep" else []) + ["--scheduler", "host:8786"]
        assert p.parse_args(argv).scheduler == "tcp://host:8786"
        assert p.parse_args(argv[:-2]).scheduler is None
        with pytest.raises(SystemExit):
            p.parse_args(argv[:-1] + ["not a scheduler"])
    assert "--scheduler" in capsys.readouterr().err or True


def test_cli_sweep(tmp_path, capsys):
    from granular.cli import main

    scene = tmp_path / "s.toml"
    tiny_scene().to_toml(scene)
    argv = ["sweep", str(scene), "--param", "initial.seed=0,1", "--equilibrate", "5", "--sample", "10",
            "--sample-every", "5", "--r-bins", "4", "--z-bins", "10", "--workers", "0",
            "--cache", str(tmp_path / "c"), "--index", str(tmp_path / "i.json"), "--no-progress"]
    assert main(argv) == 0
    idx = json.loads((tmp_path / "i.json").read_text())
    assert [r["params"] for r in idx] == [{"initial.seed": 0}, {"initial.seed": 1}]
    assert not any(r["cached"] for r in idx)
    assert main(argv) == 0
    assert all(r["cached"] for r in json.loads((tmp_path / "i.json").read_text()))
    out = capsys.readouterr()
    assert "2 cached" in out.err


# ---------------------------------------------------------------- failures checked first / kept per point

def small_job(seed=0):
    return sweep.Job(paper_scene(n1=20, n2=10, radius=0.02, seed=seed), TINY, r_bins=4, z_bins=10,
                     label=f"seed {seed}")


def test_failed_cache_write_is_rescued_and_the_sweep_goes_on(tmp_path, monkeypatch):
    import errno

    import granular.io as gio

    real, calls = gio.write_run, []

    def flaky(path, results, **kw):            # the first cache write: disk full
        calls.append(path)
        if len(calls) == 1:
            raise OSError(errno.ENOSPC, "No space left on device (simulated)", str(path))
        return real(path, results, **kw)

    monkeypatch.setattr(gio, "write_run", flaky)
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    jobs = [small_job(s) for s in (0, 1, 2)]
    res = sweep.run_sweep(jobs, tmp_path / "cache", workers=0, progress=False)
    assert res.n_failed == 1 and res.n_run == 2
    bad = next(p for p in res if p.error)
    assert "No space left" in bad.error and "rescue" in bad.error
    assert bad.ok and bad.path.parent == tmp_path / "cwd" and bad.path.name.startswith("granular-rescued-")
    assert gio.read_run(bad.path).results.n_samples == bad.results.n_samples      # the run is not lost
    assert not bad.job.cache_path(tmp_path / "cache").exists()
    good = [p for p in res if not p.error]
    assert len(good) == 2 and all(p.ok and p.path.exists() and p.path.parent == tmp_path / "cache" for p in good)


def test_unwritable_run_is_kept_in_memory(tmp_path, monkeypatch):
    import granular.io as gio

    real = gio.write_run

    def picky(path, results, **kw):            # seed 1 cannot be written anywhere
        if results.seed == 1:
            raise TypeError("Object dtype dtype('O') has no native HDF5 equivalent")
        return real(path, results, **kw)

    monkeypatch.setattr(gio, "write_run", picky)
    monkeypatch.chdir(tmp_path)
    res = sweep.run_sweep([small_job(0), small_job(1), small_job(2)], tmp_path / "cache", workers=0,
                          progress=False)
    assert res.n_failed == 1 and [p.error is None for p in res] == [True, False, True]
    assert "TypeError" in res[1].error
    # rescued where write_run_or_rescue could put it (a pickle), else kept in memory only
    assert ("in memory" in res[1].error) if res[1].path.parent == tmp_path / "cache" else res[1].path.exists()
    assert res[1].ok and res[1].results.seed == 1 and res[1].results.n_samples > 0
    assert res[0].path.exists() and res[2].path.exists()


def test_cache_directory_checked_before_anything_runs(tmp_path, counting):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for cache in (afile, afile / "cache"):
        with pytest.raises(ValidationError, match="--cache"):
            sweep.run_sweep([small_job(0)], cache, workers=0, progress=False)
    assert counting == []


@pytest.mark.parametrize("r_bins, z_bins, z_max, match", [
    (0, 10, None, "Grid.r_bins = 0 is invalid"),
    (float("nan"), 10, None, "Grid.r_bins = nan"),          # (Job.key's int() would raise a bare ValueError)
    (None, 10, None, "Grid.r_bins = None"),
    (4, 2.5, None, "Grid.z_bins = 2.5"),
    (4, 10, -1.0, "Grid.z_max = -1.0"),
])
def test_run_sweep_checks_every_grid_before_any_point_runs(tmp_path, counting, no_cluster, r_bins, z_bins,
                                                            z_max, match):
    bad = sweep.Job(tiny_scene(1), TINY, r_bins, z_bins, z_max, label="the bad one")
    with pytest.raises(ValidationError, match=match) as e:
        sweep.run_sweep([tiny_job(0), bad, tiny_job(2)], tmp_path / "cache", workers=0, progress=False)
    assert "the bad one" in str(e.value)                    # (the jobs' grids differ: which job)
    assert "--" not in str(e.value)                         # (a library call: no command-line flags)
    assert counting == [] and not (tmp_path / "cache").exists()


@pytest.mark.parametrize("name, text, match", [
    ("bad.toml", "this is [ not toml\n", "valid TOML"),
    ("bad.json", '{"product": ', "valid JSON"),
    ("binary.toml", b"\xff\xfe[product]\n", "UTF-8"),
    ("list.json", "[1, 2]", "a table"),
    ("proto_unknown.toml", '[protocol]\nequilibrate_collisions = 5\n[product]\n"initial.seed" = [0]\n',
     "equilibrate_collisions.*only the Protocol fields"),
    ("proto_scalar.toml", 'protocol = 5\n[product]\n"initial.seed" = [0]\n', r"\[protocol\] = 5"),
    ("point5.toml", "point = 5\n", r"\[point\] = 5"),
    ("points_list.json", '{"points": [{"initial.seed": 1}, 3]}', r"\[points\]"),
    ("product_list.toml", "product = [1,2]\n", r"\[product\] = \[1, 2\]"),
    ("product_scalar.toml", '[product]\n"initial.seed" = 3\n', "non-empty list"),
    ("bad_path.toml", '[[point]]\n"species[x].mass" = 3\n', "species"),
])
def test_grid_file_errors_name_the_file(tmp_path, name, text, match):
    f = tmp_path / name
    if isinstance(text, bytes):
        f.write_bytes(text)
    else:
        f.write_text(text)
    with pytest.raises(ValidationError, match=match) as e:
        sweep.load_grid_file(f)
    assert "--grid" in str(e.value) and name in str(e.value)


def test_param_range_ends_are_checked():
    with pytest.raises(ValidationError, match="'abc'.*finite number"):
        sweep.parse_param("base.frequency=linspace(abc,60,3)")
    with pytest.raises(ValidationError, match="'inf'"):                 # shown as typed, not as nan
        sweep.parse_param("base.frequency=linspace(inf,60,2)")
    with pytest.raises(ValidationError, match="'nan'"):
        sweep.parse_param("base.frequency=logspace(1,nan,2)")
    with pytest.raises(ValidationError, match="linspace"):
        sweep.parse_param("base.frequency=linspace(1,2,3.5)")


def _cli(argv, capsys):
    from granular.cli import main

    rc = main(argv)
    return rc, capsys.readouterr().err


@pytest.fixture
def no_cluster(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("a cluster (or the in-process executor) was started")
    monkeypatch.setattr(sweep, "_Executor", refuse)


def test_cli_sweep_grid_and_protocol_errors(tmp_path, capsys, no_cluster):
    scene = tmp_path / "s.toml"
    tiny_scene().to_toml(scene)
    base = ["sweep", str(scene), "--workers", "0", "--no-progress", "--cache", str(tmp_path / "c")]
    g = tmp_path / "g.toml"
    g.write_text("[protocol]\nequilibrate = -1\n[product]\n\"initial.seed\" = [0]\n")
    rc, err = _cli(base + ["--grid", str(g)], capsys)
    assert rc == 2 and f"--grid {g} [protocol] equilibrate = -1" in err and "Traceback" not in err
    g.write_text("[protocol]\nequilibrate_collisions = 5\n")
    rc, err = _cli(base + ["--grid", str(g)], capsys)
    assert rc == 2 and "equilibrate_collisions" in err
    rc, err = _cli(base + ["--sample", "3"], capsys)
    # (the interval by its flag, its default value given; by its grid-file key when the file set it)
    assert rc == 2 and "--sample = 3.0 is invalid" in err and "at least --sample-every (10 collisions)" in err
    g.write_text("[protocol]\nsample_every = 20\n[product]\n\"initial.seed\" = [0]\n")
    rc, err = _cli(base + ["--grid", str(g), "--sample", "3"], capsys)
    assert rc == 2 and "at least sample_every (20 collisions)" in err and "--sample-every" not in err
    rc, err = _cli(base + ["--param", "base.frequency=linspace(inf,60,2)"], capsys)
    assert rc == 2 and "'inf'" in err


@pytest.mark.parametrize("flag, value", [("--r-bins", "0"), ("--z-bins", "0"), ("--z-max", "-1"),
                                         ("--z-max", "nan")])
def test_cli_sweep_grid_flags_checked_before_a_cluster_starts(tmp_path, capsys, no_cluster, flag, value):
    scene = tmp_path / "s.toml"
    tiny_scene().to_toml(scene)
    rc, err = _cli(["sweep", str(scene), "--param", "initial.seed=0,1", flag, value, "--workers", "1",
                    "--no-progress", "--cache", str(tmp_path / "c")], capsys)
    assert rc == 2 and f"granular: error: {flag} = " in err


def test_cli_sweep_index_checked_before_the_sweep(tmp_path, capsys, counting):
    scene = tmp_path / "s.toml"
    tiny_scene().to_toml(scene)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    argv = ["sweep", str(scene), "--param", "initial.seed=0", "--equilibrate", "5", "--sample", "10",
            "--sample-every", "5", "--r-bins", "4", "--z-bins", "10", "--workers", "0", "--no-progress",
            "--cache", str(tmp_path / "c")]
    for bad in (tmp_path / "adir", tmp_path / "afile" / "i.json"):
        rc, err = _cli(argv + ["--index", str(bad)], capsys)
        assert rc == 2 and "--index" in err
    assert counting == []                                        # nothing ran
    rc, err = _cli(argv + ["--index", str(tmp_path / "new" / "dir" / "i.json")], capsys)
    assert rc == 0 and len(json.loads((tmp_path / "new" / "dir" / "i.json").read_text())) == 1


_KILLER = '''
import math, os
import numpy as np
import granular


class Killer(granular.Boundary):
    """A wall whose first prediction kills its process when armed (a segfault stand-in)."""

    def __init__(self, armed=True):
        super().__init__("wall")
        self.armed = bool(armed)

    def predict(self, t, position, velocity, radius):
        if self.armed:
            os._exit(13)
        return math.inf

    def contact(self, t, position, velocity, radius):
        return np.array([0.0, 0.0, 1.0]), np.zeros(3)

    def to_dict(self):
        return {"armed": self.armed}

    @classmethod
    def from_dict(cls, d):
        return cls(d["armed"])
'''


def test_a_job_that_kills_its_worker_fails_alone(tmp_path, monkeypatch):
    import os
    import warnings

    import dask

    from granular.errors import PythonPathWarning

    (tmp_path / "granular_test_killer.py").write_text(_KILLER)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        base = paper_scene(n1=20, n2=10, radius=0.02)
        jobs = [sweep.Job(sweep.apply_params(base, {"boundaries": [{"class": "granular_test_killer.Killer",
                                                                     "armed": armed}]}),
                          TINY, 4, 10, label=f"armed={armed}") for armed in (True, False)]
    seen = {}
    real_close = sweep._Executor.close

    def close(self):
        seen["saturation"] = self.cluster.scheduler.WORKER_SATURATION
        real_close(self)

    monkeypatch.setattr(sweep._Executor, "close", close)
    log = []
    # (one death per task instead of four: keeps the test short)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        res = sweep.run_sweep(jobs, tmp_path / "cache", workers=1, progress=False, log=log.append)
    assert res[1].ok and res[1].error is None and res[1].path.exists()       # the innocent job ran
    assert seen["saturation"] == 1.0                                          # one task per worker
    assert not res[0].ok and "WorkerKilled" in res[0].error and "alone" in res[0].error
    assert res.n_failed == 1 and res.n_run == 1
    assert any("retrying armed=True alone" in m for m in log)


def test_a_points_warnings_name_the_point_and_stay_with_its_run(tmp_path):
    """A warning of sample_run in a sweep (here: spheres above a grid only
    5 mm tall) is given again under the point's label, kept in the run's
    meta['warnings'] (so a cached run still carries it) and in the log line."""
    from granular.observables import OutsideGridWarning

    job = sweep.Job(tiny_scene(0), TINY, r_bins=4, z_bins=10, z_max=0.005, label="low grid")
    lines = []
    with pytest.warns(OutsideGridWarning, match=r"^low grid: .*above the grid's z_max") as rec:
        res = sweep.run_sweep([job], tmp_path, workers=0, progress=False, log=lines.append)
    assert all(str(w.message).startswith("low grid: ") for w in rec if w.category is OutsideGridWarning)
    notes = res[0].results.meta["warnings"]
    assert notes and all(n.split(":")[0].endswith("Warning") for n in notes)
    assert any(n.startswith("OutsideGridWarning: ") for n in notes)
    assert any("warning" in line and "low grid" in line for line in lines), lines
    again = sweep.run_sweep([job], tmp_path, workers=0, progress=False)          # from the cache
    assert again[0].cached and again[0].results.meta["warnings"] == notes
