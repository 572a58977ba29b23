"""Checkpoint and restart: runs survive interruption, nothing is lost.

A checkpoint is an HDF5 file holding the scene (TOML text, enough to rebuild
it) and every array of the event loop (:meth:`Simulation.get_state`): the
particles with their local clocks, the candidate events, the calendar, the
cells, the ledger and the counters.  Restoring it continues the run **bit for
bit** as if it had never stopped.

Files are written to a temporary file in the same directory, flushed, fsynced
and renamed over the old one (``os.replace``), so a kill at any moment leaves
either the previous complete checkpoint or the new one, never a torn file.

>>> with Checkpointer("run.ckpt.h5", every=60.0) as ck:     # doctest: +SKIP
...     sim.run(time=100.0, callback=ck)                     # SIGINT/SIGTERM -> checkpoint, then stop
>>> sim = load_checkpoint("run.ckpt.h5")                     # doctest: +SKIP
"""

from __future__ import annotations

import pickle
import signal
import time as _time
from pathlib import Path

import h5py
import numpy as np

from .errors import CorruptFileError, GranularError, ValidationError

__all__ = ["save_checkpoint", "load_checkpoint", "load_sampling_checkpoint", "Checkpointer",
           "Interrupted", "FORMAT"]

FORMAT = "granular-checkpoint"
FORMAT_VERSION = 1


class Interrupted(GranularError, KeyboardInterrupt):
    """The run was stopped by a signal after its checkpoint was written."""

    def __init__(self, signum, path):
        self.signum = signum
        self.path = path
        super().__init__(f"stopped by signal {signal.Signals(signum).name}; checkpoint written to {path}")


def _write_tree(group, mapping):
    for key, value in mapping.items():
        if isinstance(value, dict):
            _write_tree(group.create_group(str(key)), value)
        else:
            group.create_dataset(str(key), data=np.asarray(value))


def _read_tree(group):
    return {k: (_read_tree(v) if isinstance(v, h5py.Group) else v[()]) for k, v in group.items()}


def save_checkpoint(path, sim, sampler=None) -> Path:
    """Write ``sim``'s complete state to ``path`` atomically (and, for a
    sampling run, the :class:`granular.sampling.Sampler`'s accumulators)."""
    from . import __version__
    from .sampling import scene_to_toml_text

    from .io import atomic_h5

    with atomic_h5(path) as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["granular_version"] = __version__
        f.attrs["time"] = sim.time
        f.attrs["scene_toml"] = scene_to_toml_text(sim.scene)
        _write_tree(f.create_group("state"), sim.get_state())
        if sampler is not None:
            f.create_dataset("sampler", data=np.void(pickle.dumps(sampler, protocol=5)))
        f.attrs["complete"] = True
    return Path(path)


def load_checkpoint(path):
    """Rebuild the :class:`~granular.simulation.Simulation` saved in ``path``.

    Raises :class:`~granular.errors.CorruptFileError` for a missing,
    truncated, corrupt or foreign file.
    """
    return _load(path)[0]


def load_sampling_checkpoint(path):
    """``(simulation, sampler)`` from a checkpoint written by a sampling run."""
    sim, sampler = _load(path, want_sampler=True)
    if sampler is None:
        raise CorruptFileError(f"{path}: holds a simulation but no sampling state "
                               "(written by save_checkpoint without a sampler)")
    return sim, sampler


def _load(path, want_sampler=False):
    from .sampling import scene_from_toml_text
    from .simulation import Simulation

    path = Path(path)
    if not path.exists():
        raise CorruptFileError(f"{path}: no such checkpoint file")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise CorruptFileError(f"{path}: not a granular checkpoint "
                                       f"(format attribute {f.attrs.get('format')!r})")
            if not f.attrs.get("complete", False):
                raise CorruptFileError(f"{path}: checkpoint is incomplete")
            text = f.attrs["scene_toml"]
            state = _read_tree(f["state"])
            sampler = None
            if want_sampler and "sampler" in f:
                sampler = pickle.loads(f["sampler"][()].tobytes())
    except CorruptFileError:
        raise
    except (OSError, KeyError, ValueError, pickle.UnpicklingError, EOFError) as e:
        raise CorruptFileError(f"{path}: unreadable checkpoint ({type(e).__name__}: {e})") from e
    if isinstance(text, bytes):
        text = text.decode()
    scene = scene_from_toml_text(text)
    # the scene was saved with the state: its digests, from the version that
    # wrote the file, need not match this version's serialisation
    state.pop("scene_digest", None)
    try:
        sim = Simulation.from_state(scene, state)
    except ValidationError as e:
        raise CorruptFileError(f"{path}: the state does not belong to the file's scene ({e})") from e
    return sim, sampler


class Checkpointer:
    """A ``callback`` for :meth:`Simulation.run` that writes a checkpoint every
    ``every`` wall seconds, and — inside a ``with`` block — on SIGINT or
    SIGTERM, after which the run stops with :class:`Interrupted`.

    The compiled loop returns to Python every chunk of events (a fraction of
    a second), so a signal is answered promptly and always between events.
    """

    def __init__(self, path, every: float | None = 300.0, save=None):
        self.path = Path(path)
        self._save = save if save is not None else save_checkpoint
        self.every = every
        self._last = _time.monotonic()
        self._signal = None
        self._old = {}
        self.written = 0

    def __call__(self, sim):
        if self._signal is not None:
            self._save(self.path, sim)
            self.written += 1
            raise Interrupted(self._signal, self.path)
        if self.every is not None and _time.monotonic() - self._last >= self.every:
            self.save(sim)

    def save(self, sim):
        self._save(self.path, sim)
        self.written += 1
        self._last = _time.monotonic()

    def _handler(self, signum, frame):
        self._signal = signum

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._handler)
            except ValueError:      # not in the main thread: periodic checkpoints only
                pass
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()
        return False
