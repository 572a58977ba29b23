"""Checkpoint and restart (issue "Reliability", item 2): bit-identical
continuation, atomic files, corrupt files reported, signals answered."""
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from granular import Simulation
from granular.checkpoint import Checkpointer, Interrupted, load_checkpoint, save_checkpoint
from granular.errors import CorruptFileError
from granular.scene import paper_scene


def _same(a, b):
    assert a.time == b.time
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    ca, cb = a.counters, b.counters
    for k in ("events", "pair", "wall", "base", "cell", "stale"):
        assert ca[k] == cb[k], k
    np.testing.assert_array_equal(a.ledger.count, b.ledger.count)
    np.testing.assert_array_equal(a.ledger.energy, b.ledger.energy)


def test_restart_is_bit_identical(tmp_path):
    scene = paper_scene(n1=60, n2=40, seed=3)
    a = Simulation(scene)
    a.run(events=20_000)
    path = save_checkpoint(tmp_path / "c.h5", a)
    a.run(events=30_000)
    b = load_checkpoint(path)
    assert b._engine.check_calendar()
    b.run(events=30_000)
    _same(a, b)
    assert a._engine.check_calendar() and b._engine.check_calendar()


def test_restart_through_time_limit(tmp_path):
    scene = paper_scene(n1=40, n2=20, seed=5)
    a = Simulation(scene)
    a.run(time=0.05)
    b = load_checkpoint(save_checkpoint(tmp_path / "c.h5", a))
    a.run(time=0.1)
    b.run(time=0.1)
    _same(a, b)


def test_corrupt_and_foreign_files(tmp_path):
    with pytest.raises(CorruptFileError, match="no such"):
        load_checkpoint(tmp_path / "missing.h5")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"garbage" * 100)
    with pytest.raises(CorruptFileError):
        load_checkpoint(bad)
    sim = Simulation(paper_scene(n1=20, n2=10))
    good = save_checkpoint(tmp_path / "good.h5", sim)
    data = good.read_bytes()
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptFileError):
        load_checkpoint(trunc)
    import h5py
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1
    with pytest.raises(CorruptFileError, match="not a granular checkpoint"):
        load_checkpoint(foreign)


def test_failed_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    sim = Simulation(paper_scene(n1=20, n2=10))
    path = save_checkpoint(tmp_path / "c.h5", sim)
    before = path.read_bytes()
    sim.run(events=1000)

    def boom(*a, **k):
        raise RuntimeError("disk full")
    monkeypatch.setattr(sim, "get_state", boom)
    with pytest.raises(RuntimeError):
        save_checkpoint(path, sim)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.h5"]   # no temporary left behind


def test_sigterm_writes_checkpoint_and_resumes(tmp_path):
    ck = tmp_path / "run.ckpt.h5"
    script = textwrap.dedent(f"""
        import os, signal, sys
        from granular import Simulation
        from granular.checkpoint import Checkpointer, Interrupted
        from granular.scene import paper_scene
        sim = Simulation(paper_scene(n1=60, n2=40, seed=2))
        sim.run(events=5000)
        sent = []
        def cb(s):
            if not sent:
                sent.append(1)
                os.kill(os.getpid(), signal.SIGTERM)
            ck(s)
        with Checkpointer({str(ck)!r}, every=None) as ck:
            try:
                sim.run(events=10_000_000, callback=cb)
            except Interrupted as e:
                print("INTERRUPTED", sim.counters["events"], flush=True)
                sys.exit(3)
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 3, r.stderr
    events = int(r.stdout.split()[-1])
    sim = load_checkpoint(ck)
    assert sim.counters["events"] == events
    sim.run(events=1000)
    sim.check()


def test_periodic_checkpoints(tmp_path):
    sim = Simulation(paper_scene(n1=30, n2=20))
    ck = Checkpointer(tmp_path / "p.h5", every=0.0)
    sim.run(events=450_000, callback=ck)
    assert ck.written >= 2
    assert load_checkpoint(tmp_path / "p.h5").counters["events"] == sim.counters["events"]


def test_energy_ledger_closes():
    """Energy injected (base, stabilisers) minus dissipated (pairs, wall) equals
    the change of kinetic + potential energy, to rounding (issue "Reliability" 3)."""
    sim = Simulation(paper_scene(n1=200, n2=100, seed=4))
    e0 = sim.kinetic_energy() + sim.potential_energy()
    sim.run(collisions_per_particle=300)
    e1 = sim.kinetic_energy() + sim.potential_energy()
    led = sim.ledger
    assert led.injected() > 0 and led.dissipated() > 0
    assert abs((e1 - e0) - led.net()) <= 1e-12 * (led.injected() + led.dissipated())


def test_sampling_resume_is_bit_identical(tmp_path):
    """A sampling run interrupted mid-way (after a checkpoint) and resumed gives
    exactly the results of an uninterrupted run."""
    from granular.checkpoint import Checkpointer
    from granular.sampling import Protocol, Sampler, resume_sampling, sample_run

    scene = paper_scene(n1=60, n2=40, seed=8)
    proto = Protocol(equilibrate=20, sample_every=5, sample=60)
    ref = sample_run(Simulation(scene), proto)

    sim = Simulation(scene)
    sampler = Sampler(sim, proto)
    ck_path = tmp_path / "s.ckpt.h5"
    calls = []

    class Stop(Exception):
        pass

    orig = Sampler._sample_once

    def stop_after_five(self, s):
        orig(self, s)
        if self.n == 5:
            from granular.checkpoint import save_checkpoint
            save_checkpoint(ck_path, s, sampler=self)
            calls.append(1)
            raise Stop
    Sampler._sample_once = stop_after_five
    try:
        with pytest.raises(Stop):
            sampler.run(sim)
    finally:
        Sampler._sample_once = orig
    assert calls
    res, sim2 = resume_sampling(ck_path)
    assert res.n_samples == ref.n_samples
    for name in ("eta_z", "T_z", "rate", "mean_energy"):
        np.testing.assert_array_equal(np.asarray(res[name].mean), np.asarray(ref[name].mean))
    np.testing.assert_array_equal(res.ledger.count, ref.ledger.count)
