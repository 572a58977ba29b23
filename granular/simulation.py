"""Simulation: a Scene on the compiled event loop.

``Simulation(scene)`` turns the validated, frozen scene into the loop's C
arrays once (HOOMD's "attach"): the boundaries of the container and base, the
collision rule, the cell grid.  Plain-Python Boundary or CollisionRule
subclasses are detected here and routed through the generic path (one
:class:`~granular.errors.PythonPathWarning`); compiled ones run at full speed.
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
import math
import numbers
import os
import sys
import time as _time
import warnings
from collections import Counter
from collections.abc import Mapping

import attrs
import numpy as np

from granular_ext._loop import MAX_AXIS_CELLS

from .errors import CollapseError, PythonPathWarning, ValidationError
from .ledger import KINDS, Ledger, boundary_label, ledger_kinds
from .scene import _TOL, Scene, _check_placement, _overlapping_pairs, _short

__all__ = ["Simulation", "RunStats", "ENGINE_VERSION"]

#: version of the event loop's numerics: bump it whenever a change can alter
#: trajectories, so that cached sweep results are recomputed
#: (loop17: an open top's z layers hashed where the grid is cut or wider than
#: 62 cells, and a cell budget per particle in large scenes; the scenes of
#: tests/test_engine_digests.py run as in loop16, bit for bit)
ENGINE_VERSION = "0.1.0+loop17"
#: events per call into the compiled loop: between calls Python handles
#: signals (Ctrl-C, SIGTERM), progress callbacks and checkpoints
CHUNK_EVENTS = 200_000
#: cells of the grid at most in small scenes, and ...
MAX_CELLS = 4_000_000
#: ... per particle in larger ones (cell_budget): a cell costs its list head
#: (4 bytes) and its boundary mask (1 byte)
CELLS_PER_PARTICLE = 6
#: memory a simulation takes per particle, placement included, at most (bytes;
#: measured peaks (VmHWM) 400-500 B a sphere at N = 10^6 to 5 x 10^6: boxes
#: at packing 0.3 with cells or lists, the paper's bed widened, with margin)
MEMORY_PER_PARTICLE = 700
#: ... and per cell of the grid (its head, boundary mask and occupancy bits, with margin)
MEMORY_PER_CELL = 8


#: seconds of set-up before its progress bar shows
PROGRESS_DELAY = 3.0


class _SetupProgress:
    """The set-up's tqdm bar (placement, cell grid, first predictions,
    overlap check), shown on a terminal (stderr a TTY; ``progress=True``
    asks for it anywhere) once the set-up has taken PROGRESS_DELAY seconds."""

    def __init__(self, progress, n: int):
        if progress is None:
            progress = bool(getattr(sys.stderr, "isatty", lambda: False)())
        self.bar = None
        if progress and n:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=n, desc="set-up: placement", unit="sphere", unit_scale=True,
                            delay=PROGRESS_DELAY, leave=False, file=sys.stderr)

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.set_description(f"set-up: {stage}", refresh=False)
            self.bar.n = done
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def cell_budget(n_particles: int) -> int:
    """The most cells a grid of ``n_particles`` may have: MAX_CELLS, or
    CELLS_PER_PARTICLE a particle, within the engine's 32-bit cell index."""
    return min(2 ** 31 - 1, max(MAX_CELLS, CELLS_PER_PARTICLE * int(n_particles)))


def available_memory() -> int | None:
    """Bytes of memory this machine can still give (MemAvailable + SwapFree), or None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            info = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in f if ":" in line}
        return info.get("MemAvailable", 0) + info.get("SwapFree", 0) or None
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def memory_estimate(scene: Scene) -> int:
    """An upper estimate of the bytes a simulation of ``scene`` allocates."""
    return scene.n_particles * MEMORY_PER_PARTICLE + cell_budget(scene.n_particles) * MEMORY_PER_CELL


def check_memory(scene: Scene) -> None:
    """Refuse, before allocating, a scene whose estimated memory this machine lacks."""
    need = memory_estimate(scene)
    have = available_memory()
    if have is not None and need > have:
        raise ValidationError("species.count", scene.n_particles,
                              f"a scene whose estimated memory fits the machine's: {need / 2 ** 30:.1f} GiB "
                              f"needed ({MEMORY_PER_PARTICLE} B a particle and the cell grid), "
                              f"{have / 2 ** 30:.1f} GiB available")


@attrs.frozen
class RunStats:
    """What one call of :meth:`Simulation.run` did (``collisions``: pair,
    wall and base impacts, a pair collision counted once)."""

    events: int
    collisions: int
    simulated_time: float
    wall_seconds: float

    @property
    def events_per_s(self) -> float:
        return self.events / self.wall_seconds if self.wall_seconds > 0 else float("nan")

    @property
    def collisions_per_s(self) -> float:
        return self.collisions / self.wall_seconds if self.wall_seconds > 0 else float("nan")


#: parts of Scene.to_dict() a state does not depend on (the initial condition
#: is replaced by the state's particles)
_STATE_FREE_PARTS = ("type", "format_version", "initial")
#: the digest of an absent part (JSON null)
_ABSENT = hashlib.sha256(b"null").hexdigest()


def _scene_digests(scene: Scene) -> dict | None:
    """sha256 hex digest of each part of ``scene.to_dict()`` that a state
    depends on ("base" and "rule" also when absent); None if the scene is
    not serialisable."""
    try:
        d = scene.to_dict()
        d.setdefault("base", None)
        d.setdefault("rule", None)
        return {k: hashlib.sha256(json.dumps(v, sort_keys=True, separators=(",", ":"),
                                             allow_nan=False).encode("utf-8")).hexdigest()
                for k, v in d.items() if k not in _STATE_FREE_PARTS}
    except (ValidationError, TypeError, ValueError):
        return None


def _text(value) -> str:
    """A string stored in a state (str, bytes or a 0-d NumPy string array)."""
    v = np.asarray(value).item() if not isinstance(value, (str, bytes)) else value
    return v.decode() if isinstance(v, bytes) else str(v)


#: the arrays of a state the event loop reads (Engine.set_state): every one
#: must be there
_STATE_REQUIRED = ("P", "species", "mass", "perm", "head", "E", "lc", "le", "lec", "ncoll",
                   "cnext", "cprev", "cc", "CT", "CD", "scalars_f", "scalars_i", "ring", "nl", "nn")


class _StateArrayError(ValidationError):
    """A state array of the wrong shape or dtype (a ValidationError naming the
    array, in the words of the event loop's own check)."""

    def __init__(self, name, arr, expected, hint=None):
        super().__init__(f"state[{name!r}]", f"{arr.shape} / {arr.dtype}", expected, hint)
        msg = f"state array {name!r} has shape {arr.shape} / {arr.dtype}, expected {expected}"
        self.args = (msg + (f" ({hint})" if hint else ""),)


def _state_array(state, name, shape, dtype, what=""):
    """``state[name]`` as an array of exactly ``shape`` (None: any length of
    a 1-d array) and ``dtype`` (a dtype, a tuple of allowed dtypes, or a
    NumPy kind string such as "i" or "f")."""
    a = np.asarray(state[name])
    if isinstance(dtype, str):
        ok_dtype = a.dtype.kind in dtype and a.dtype.names is None
        want_dtype = {"i": "an integer dtype", "f": "a floating dtype"}.get(dtype, dtype)
    else:
        dtypes = dtype if isinstance(dtype, tuple) else (dtype,)
        ok_dtype = any(a.dtype == np.dtype(d) for d in dtypes)
        want_dtype = " or ".join(str(np.dtype(d)) for d in dtypes)
    ok_shape = a.ndim == 1 if shape is None else a.shape == tuple(shape)
    if not (ok_dtype and ok_shape):
        raise _StateArrayError(name, a, f"{'(any,)' if shape is None else tuple(shape)} / {want_dtype}",
                               what or None)
    return a


def _check_index_range(name, a, lo, hi, what):
    """Every entry of the integer array ``a`` (``state[name]``, or a field of
    it: name "E/pj") in ``lo`` to ``hi - 1`` (the event loop indexes its
    arrays with them, unchecked)."""
    if a.size and (int(a.min()) < lo or int(a.max()) >= hi):
        k = int(np.flatnonzero((a < lo) | (a >= hi))[0])
        field = "".join(f"[{part!r}]" for part in name.split("/"))
        raise ValidationError(f"state{field}[{k}]", int(a.reshape(-1)[k]), f"{what}: {lo} to {hi - 1}",
                              "the state is corrupt")


def _check_state_arrays(scene: Scene, state, N: int, P: np.ndarray) -> None:
    """The presence, shape, dtype (and for indices the range) of every
    array the event loop reads from a state, checked before any compiled
    code runs: a bad array is a ValidationError naming it, never a crash
    or a silent misreading inside Engine.set_state."""
    from granular_ext._loop import EV_DTYPE, LIST_ENTRY_SHIFT, RING

    S = scene.n_species
    bad = ~np.isfinite(P[:, :7])
    if bad.any():
        row, col = (int(x) for x in np.argwhere(bad)[0])
        what = ("x", "y", "z", "vx", "vy", "vz", "local clock")[col]
        raise ValidationError(f"state['P'][{row}, {col}] (the {what} of a particle)", float(P[row, col]),
                              "a finite number", "the state is corrupt")
    grid_n = None
    if "grid" in state:
        grid = state["grid"]
        if not isinstance(grid, Mapping):
            raise ValidationError("state['grid']", _short(grid), "a dict of 'lo', 'size' and 'n', "
                                  "as Simulation.get_state() gives")
        for key in ("lo", "size", "n"):
            if key not in grid:
                raise ValidationError(f"state['grid'][{key!r}]", None, "an array of Simulation.get_state()",
                                      "missing")
        lo = _state_array(grid, "lo", (3,), "f", "the grid's lower corner")
        size = _state_array(grid, "size", (3,), "f", "the grid's cell size")
        n = _state_array(grid, "n", (3,), "i", "the grid's cells per axis")
        if not (np.isfinite(lo).all() and np.isfinite(size).all() and (size > 0).all()):
            raise ValidationError("state['grid']", _short({"lo": lo.tolist(), "size": size.tolist()}),
                                  "a finite lower corner and finite cell sizes > 0", "the state is corrupt")
        if (n >= 1).all() and (n <= MAX_AXIS_CELLS).all():
            grid_n = tuple(int(x) for x in n)
            span = int(n[2])
            if "span" in grid:
                span = int(_state_array(grid, "span", (), "i", "the grid's z layers (hashed above n[2])"))
                if not int(n[2]) <= span <= MAX_AXIS_CELLS:
                    raise ValidationError("state['grid']['span']", span,
                                          f"{int(n[2])} (the grid's n[2]) to {MAX_AXIS_CELLS}",
                                          "the state is corrupt")
            grid_span = (grid_n[0], grid_n[1], span)
        # (cells per axis out of range: the engine names them, before set_state)
    shell = None
    if "shell" in state:
        sh = np.asarray(state["shell"])
        if sh.shape != () or sh.dtype.kind not in "fi" or not (np.isfinite(sh) and sh >= 0):
            raise ValidationError("state['shell']", _short(state["shell"]),
                                  "a finite number >= 0 (the neighbour-list shell)")
        shell = float(sh)
    if "wall_seconds" in state:
        ws = np.asarray(state["wall_seconds"])
        if ws.shape != () or ws.dtype.kind not in "fi" or not np.isfinite(ws):
            raise ValidationError("state['wall_seconds']", _short(state["wall_seconds"]),
                                  "a finite number of seconds")
    per_particle = f"one per particle, N = {N}"
    _state_array(state, "P", (N, 8), np.float64, per_particle)
    _state_array(state, "species", (N,), np.int32, per_particle)
    _state_array(state, "mass", (N,), np.float64, per_particle)
    _state_array(state, "perm", (N,), np.int32, per_particle)
    _state_array(state, "ncoll", (N,), np.int64, per_particle)
    E = _state_array(state, "E", (N,), EV_DTYPE, "the candidate events, one record per particle")
    boundaries, _ = _build_boundaries(scene)
    n_bounds = len(boundaries)
    for field, lo, hi, what in (("pj", -1, N, "a partner's index or -1"),
                                ("pj2", -2, N, "a partner's index, -1 or -2"),
                                ("bk", -1, n_bounds, f"a boundary index (the scene has {n_bounds}) or -1"),
                                ("cd", -2, 6, "a crossing direction")):
        _check_index_range(f"E/{field}", E[field], lo, hi, what)
    rows = _ledger_rows(boundaries)
    fmt = int(np.asarray(state["state_format"]))
    spin_arrays = ("lr", "lrc") if fmt >= 3 else ()
    for name, dtype in (("lc", np.int64), ("le", np.float64), ("lec", np.float64),
                        *((k, np.float64) for k in spin_arrays)):
        if name not in state:
            raise ValidationError(f"state[{name!r}]", None, "an array of Simulation.get_state()", "missing")
        _state_array(state, name, (rows * S * S,), dtype, f"the ledger, {rows} rows x {S} x {S} species")
    if fmt >= 3 and getattr(scene.rule, "needs_spin", False):
        if "W" not in state:
            raise ValidationError("state['W']", None, "the spins of a scene of rough spheres, as "
                                  "Simulation.get_state() gives", "missing")
        W = _state_array(state, "W", (N, 3), np.float64, "one angular velocity per particle")
        if not np.isfinite(W).all():
            row, col = (int(x) for x in np.argwhere(~np.isfinite(W))[0])
            raise ValidationError(f"state['W'][{row}, {col}]", float(W[row, col]), "a finite angular velocity",
                                  "the state is corrupt")
    head = _state_array(state, "head", None if grid_n is None else (int(np.prod(grid_n)),), np.int32,
                        "one entry per cell of the state's grid" if grid_n is None else
                        f"one entry per cell of the state's grid, {' x '.join(map(str, grid_n))}")
    _check_index_range("head", head, -1, N, "a particle index or -1")
    for name in ("cnext", "cprev"):
        a = _state_array(state, name, (N,), np.int32, per_particle)
        _check_index_range(name, a, -1, N, "a particle index or -1")
    cc = _state_array(state, "cc", (3 * N,), np.int32, "3 cell coordinates per particle")
    if grid_n is not None and N:
        bad = (cc.reshape(N, 3) < 0) | (cc.reshape(N, 3) >= np.array(grid_span))
        if bad.any():
            k = int(np.flatnonzero(bad.reshape(-1))[0])
            raise ValidationError(f"state['cc'][{k}]", int(cc[k]), f"a cell coordinate along axis {k % 3}: "
                                  f"0 to {grid_span[k % 3] - 1}", "the state is corrupt")
    if shell is not None:
        has_g = bool(np.any(np.asarray(scene.gravity, dtype=float) != 0.0))
        use_nl = shell > 0.0
        slots = 4 * N if has_g and not use_nl else 4
        for name, dtype in (("CT", np.float64), ("CD", np.int8)):
            if name in state:
                _state_array(state, name, (slots,), dtype,
                             "4 slots per particle under gravity with cells, else 4 in all")
        if use_nl:
            nn = _state_array(state, "nn", (N,), np.int32, f"the neighbour-list counts, {per_particle}")
            lists = _state_array(state, "nl", None, np.int32, "the neighbour lists, N K entries")
            K = lists.size // N if N else 0
            if (N == 0 and lists.size) or (N and (lists.size % N or int(nn.max()) > K or int(nn.min()) < 0)):
                raise _StateArrayError("nl", lists, f"(N K,) / int32 with N = {N} and K at least the "
                                       f"largest count in 'nn' ({int(nn.max()) if N else 0})")
            shift = LIST_ENTRY_SHIFT
            if N:           # the entries in use: (partner << shift) | image code
                used = lists.reshape(N, K)[np.arange(K)[None, :] < nn[:, None]].astype(np.int64)
                j, code = used >> shift, used & ((1 << shift) - 1)
                bad = (used < 0) | (j >= N) | (code >= 27)
                if bad.any():
                    raise ValidationError("state['nl']", _short(used[bad][:5]), f"entries of partners 0 to "
                                          f"{N - 1} and image codes 0 to 26", "the state is corrupt")
        else:
            for name in ("nl", "nn"):
                _state_array(state, name, (0,), np.int32, "no neighbour lists: the state's shell is 0")
    else:
        for name in ("CT", "CD", "nl", "nn"):
            if name in state:
                _state_array(state, name, None, {"CD": np.int8, "CT": np.float64}.get(name, np.int32))
    _state_array(state, "scalars_f", (4,), "f", "the loop's 4 real scalars")
    _state_array(state, "scalars_i", (16,), "i", "the loop's 16 integer scalars")
    ring = _state_array(state, "ring", (RING,), "i", "the recent-particle ring")
    _check_index_range("ring", ring, -1, N, "a particle index or -1")


def _check_rule_state(scene: Scene, state, N: int) -> None:
    """A state's "rule" entry against the state a fresh copy of the scene's
    rule keeps (the rule's own set_state reads it unchecked, compiled)."""
    rule = scene.rule
    if "rule" not in state or rule is None or not (hasattr(rule, "get_state") and hasattr(rule, "set_state")):
        return
    fresh = copy.copy(rule)
    fresh.attach(N, scene.n_species)
    want = fresh.get_state()
    if not isinstance(want, Mapping):
        return
    got = state["rule"]
    if not isinstance(got, Mapping):
        raise ValidationError("state['rule']", _short(got), f"a dict of {sorted(want)}, as "
                              f"{type(rule).__name__}.get_state() gives")
    for key, ref in want.items():
        if not isinstance(ref, np.ndarray):
            continue
        if key not in got:
            raise ValidationError(f"state['rule'][{key!r}]", None, f"an array of {type(rule).__name__}"
                                  ".get_state()", "missing")
        a = np.asarray(got[key])
        if a.shape != ref.shape or a.dtype.kind not in "biuf":
            raise _StateArrayError(f"rule/{key}", a, f"{ref.shape} / {ref.dtype}",
                                   f"the state of the scene's {type(rule).__name__}")


def _check_state_positions(scene: Scene, x, y, z, radii) -> None:
    """Every particle of a state inside the container and above the base's
    lowest point (positions are taken at each particle's own clock, so a
    moving base is checked at its lowest; periodic axes wrapped)."""
    pos = np.stack([x, y, z], axis=1).astype(float)
    c = scene.container
    lengths = getattr(c, "lengths", None)
    if lengths is not None:
        for ax in range(3):
            if c.periodic[ax]:
                pos[:, ax] = np.mod(pos[:, ax], lengths[ax])
                pos[:, ax][pos[:, ax] >= lengths[ax]] = 0.0
    bottom = None if scene.base is None else scene.base.bottom
    out = c.first_outside(pos, radii, bottom, 1e-6 * scene.max_diameter)
    if out is not None:
        i, allowed, hint = out
        raise ValidationError(f"state: position of particle {i}", tuple(float(v) for v in pos[i]), allowed,
                              f"{hint}; the state was taken from another scene or is corrupt")


def _check_state(scene: Scene, state, masses_from: str = "scene") -> tuple[np.ndarray, dict | None]:
    """Check that ``state`` (from :meth:`Simulation.get_state`) belongs to
    ``scene``: its particle count, species, radii and, when it records them,
    the digests of the scene's parts; then that every array the event loop
    reads is there with its shape and dtype (ValidationError naming it, before
    any compiled code runs).  Returns the state's masses in the user's
    particle order (a state may set masses per particle) and the scene's
    digests (None if not computed)."""
    if not isinstance(state, Mapping):
        raise ValidationError("state", _short(state), "a dict from Simulation.get_state()")
    _check_state_format(state)
    for key in _STATE_REQUIRED:
        if key not in state:
            raise ValidationError(f"state[{key!r}]", None, "an array of Simulation.get_state()",
                                  "missing")
    N = scene.n_particles
    P = np.asarray(state["P"])
    if P.ndim != 2 or P.shape[1] != 8:
        raise ValidationError("state['P'].shape", P.shape, "(N, 8), as Simulation.get_state() gives")
    if P.shape[0] != N:
        raise ValidationError("state: number of particles", P.shape[0], f"{N}, the scene's",
                              "the state was taken from another scene")
    if P.dtype != np.float64:
        raise _StateArrayError("P", P, f"{(N, 8)} / float64")
    perm = np.asarray(state["perm"])
    if perm.shape != (N,) or perm.dtype.kind not in "iu" or not np.array_equal(np.sort(perm), np.arange(N)):
        raise ValidationError("state['perm']", _short(perm), f"a permutation of 0 to {N - 1}")

    def user(name, arr):
        a = np.asarray(arr)
        if a.shape != (N,):
            raise ValidationError(f"state[{name!r}].shape", a.shape, f"({N},), one value per particle")
        out = np.empty_like(a)
        out[perm] = a
        return out

    for name, dtype in (("species", np.int32), ("mass", np.float64)):
        a = np.asarray(state[name])
        if a.dtype != dtype:
            raise _StateArrayError(name, a, f"{(N,)} / {np.dtype(dtype)}")
    species = user("species", state["species"])
    S = scene.n_species
    bad = (species < 0) | (species >= S)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValidationError(f"state: species of particle {i}", int(species[i]),
                              f"a species index from 0 to {S - 1} (the scene has {S} species)")
    other = "the state was taken from another scene"
    got = tuple(int(n) for n in np.bincount(species.astype(np.int64), minlength=S))
    if got != tuple(scene.counts):
        raise ValidationError("state: particles per species", got, f"{tuple(scene.counts)}, the scene's",
                              other)
    want = scene.species_of
    if not np.array_equal(species, want):
        i = int(np.flatnonzero(species != want)[0])
        raise ValidationError(f"state: species of particle {i}", int(species[i]),
                              f"{int(want[i])}, the scene's", other)
    radii = user("P[:, 7]", P[:, 7])
    want = scene.radii
    bad = ~np.isclose(radii, want, rtol=1e-12, atol=0.0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValidationError(f"state: radius of particle {i}", float(radii[i]),
                              f"{float(want[i])!r}, the scene's", other)
    masses = user("mass", state["mass"]).astype(float)
    if not np.all(np.isfinite(masses) & (masses > 0)):
        i = int(np.flatnonzero(~(np.isfinite(masses) & (masses > 0)))[0])
        raise ValidationError(f"state: mass of particle {i}", float(masses[i]), "a finite number > 0")
    recorded = state.get("scene_digest")
    digests = _scene_digests(scene) if recorded is not None else None
    if digests is not None:
        if not isinstance(recorded, Mapping):
            raise ValidationError("state['scene_digest']", _short(recorded),
                                  "a dict of digests, as Simulation.get_state() gives")
        diff = [k for k, v in recorded.items() if _text(v) != digests.get(k, _ABSENT)]
        if diff:
            raise ValidationError(", ".join(f"scene.{k}" for k in diff),
                                  _short(getattr(scene, diff[0], None)) if len(diff) == 1 else
                                  _short(tuple(getattr(scene, k, None) for k in diff)),
                                  "as in the scene the state was taken from (the state records a "
                                  "digest of each part of its scene, and these differ)",
                                  "restore a state onto its own scene; to restore it anyway, delete "
                                  "state['scene_digest']")
    if masses_from == "scene":
        want = scene.masses
        bad = ~np.isclose(masses, want, rtol=1e-12, atol=0.0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValidationError(f"state: mass of particle {i}", float(masses[i]),
                                  f"{float(want[i])!r}, the scene's",
                                  "to keep masses set per particle in the state, pass masses='state'")
    elif masses_from != "state":
        raise ValidationError("masses", masses_from, "'scene' (the scene's masses, checked) or 'state'")
    _check_state_positions(scene, user("P[:, 0]", P[:, 0]), user("P[:, 1]", P[:, 1]),
                           user("P[:, 2]", P[:, 2]), radii)
    for key, finite in (("scalars_f", False), ("le", True), ("lec", True), ("lr", True), ("lrc", True)):   # (a clock may be -inf)
        if key in state:
            a = np.asarray(state[key]).ravel()
            bad = ~np.isfinite(a) if finite else np.isnan(a)
            if a.dtype.kind == "f" and bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise ValidationError(f"state[{key!r}][{k}]", float(a[k]),
                                      "a finite number" if finite else "a number (not NaN)",
                                      "the state is corrupt: time and energies would turn NaN")
    _check_state_arrays(scene, state, N, P)
    _check_rule_state(scene, state, N)
    return masses, digests


def _check_state_format(state) -> None:
    """The state's format must be one the event loop reads (READABLE_FORMATS)."""
    from granular_ext._state import READABLE_FORMATS

    fmt = state.get("state_format")
    a = np.asarray(fmt) if fmt is not None else None
    if a is None or a.shape != () or a.dtype.kind not in "iu" or int(a) not in READABLE_FORMATS:
        raise ValidationError("state['state_format']", 1 if fmt is None else _short(fmt),
                              f"{' or '.join(map(str, READABLE_FORMATS))}, the event loop's state formats",
                              "a state without 'state_format' is of format 1 (granular-edmd "
                              "0.1.0+loop16 and earlier): resume it with that version, or start "
                              "the run again")


def _check_spins(spins, n: int, has_spin: bool) -> np.ndarray:
    """Initial angular velocities: an (N, 3) array of finite numbers (rad/s),
    only for a scene whose rule keeps spins."""
    if not has_spin:
        raise ValidationError("spins", _short(spins), "None: the scene's rule keeps no spins "
                              "(spins need a granular.RoughRule)")
    try:
        w = np.array(spins, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValidationError("spins", _short(spins), f"an ({n}, 3) array of angular velocities "
                              "(rad/s)") from None
    if w.shape != (n, 3):
        raise ValidationError("spins.shape", w.shape, f"({n}, 3): one angular velocity per particle")
    bad = ~np.isfinite(w)
    if bad.any():
        i, k = (int(x) for x in np.argwhere(bad)[0])
        raise ValidationError(f"spins[{i}, {k}]", float(w[i, k]), "a finite angular velocity (rad/s)")
    return w


def _ledger_rows(boundaries) -> int:
    """Rows of the engine's ledger: the fixed kinds', then each boundary's own."""
    return max(len(KINDS), 1 + max((b.ledger_row for b in boundaries), default=0))


def _build_boundaries(scene: Scene) -> tuple[list, tuple[str, ...]]:
    """The boundaries the loop runs: the container's walls, the base's, then the
    user's extra boundaries (copied, so a scene can be run many times); and the
    ledger's kind names (KINDS, then the labels of boundaries with rows of their own)."""
    out = list(scene.container.boundaries(scene.base))
    if scene.base is not None:
        out.append(scene.base.boundary())
    own = len(out)
    out.extend(copy.copy(x) for x in scene.boundaries)
    labels = [boundary_label(b, f"boundaries[{i - own}].label" if i >= own else f"{type(b).__name__}.label")
              for i, b in enumerate(out)]
    kinds, rows = ledger_kinds(labels)
    for b, row in zip(out, rows):
        b.ledger_row = row          # (a labelled boundary books in a row of its own)
    return out, kinds


def _inside_takes_time(boundary) -> bool:
    """Whether ``boundary.inside`` takes the time as a third argument
    (``inside(positions, radii, t)``: a moving boundary's domain changes)."""
    try:
        params = inspect.signature(boundary.inside).parameters.values()
    except (TypeError, ValueError):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 3 or any(p.kind is p.VAR_POSITIONAL for p in params)


def _natural_event_rate(scene: Scene, velocities: np.ndarray) -> float:
    """N times the scene's own frequency: the largest of the drive frequency,
    rms speed / smallest diameter and sqrt(|g| / smallest diameter) (0 when
    nothing sets one).  A healthy run's event rate is 1-10^3 times this (a
    dense gas's mean free path is a small part of a diameter); the rate rule
    stops a run at 10^6 times it, or 10^6 times its own lowest window."""
    d = min(sp.diameter for sp in scene.species if sp.count) if scene.n_particles else 0.0
    if not d > 0.0:
        return 0.0
    f = 0.0
    if scene.base is not None and scene.base.frequency is not None:
        f = float(scene.base.frequency)
    v = np.asarray(velocities, dtype=float)
    if len(v):
        f = max(f, float(np.sqrt((v * v).sum(axis=1).mean())) / d)
    f = max(f, math.sqrt(float(np.linalg.norm(scene.gravity)) / d))
    return scene.n_particles * f


def _z_range(scene: Scene, positions: np.ndarray, d: float) -> tuple[float | None, float, float]:
    """(base bottom or None, z_lo, z_hi): the z range an open top's grid
    spans, from the base's lowest point (or the lowest sphere) up to well
    above the fill."""
    bottom = None if scene.base is None else scene.base.bottom
    if bottom is not None:
        z_lo = bottom
    else:
        z_lo = float(positions[:, 2].min()) - d if len(positions) else 0.0
    z_hi = max(2.0 * scene.fill_height(), float(positions[:, 2].max()) + d, z_lo + 40 * d)
    return bottom, z_lo, z_hi


def _grid(scene: Scene, positions: np.ndarray, shell: float = 0.0):
    """Cell grid (lower corner, cell size, cells per axis, periodic, box):
    cells no smaller than the largest diameter (plus the neighbour-list
    shell), at most cell_budget(N) of them and MAX_AXIS_CELLS along an axis
    (the engine's 16-bit cell coordinates): beyond, the cells are larger.
    For an open top (a cylinder) the z range is _z_range's, and _z_span
    says how many layers a record may take above it."""
    d = scene.max_diameter + shell
    bottom, z_lo, z_hi = _z_range(scene, positions, d)
    return scene.container.cell_grid(d, bottom, z_lo, z_hi, cell_budget(scene.n_particles), MAX_AXIS_CELLS)


def _z_span(scene: Scene, positions: np.ndarray, grid, shell: float = 0.0) -> int:
    """The z layers the cell records of ``grid`` (_grid's) may take.  Where
    an open top's z range is cut by the cell budget, or the walks cannot read
    occupancy bits anyway (more than 62 cells along x or y, or lists), the z
    axis is hashed: MAX_AXIS_CELLS true layers on the grid's n[2], so that
    nothing above the range piles into its top layer.  Else n[2]: a narrow
    uncut grid keeps its open top layer (and its bit walks)."""
    lo, size, n = grid[0], grid[1], grid[2]
    if not scene.container.open_top:
        return n[2]
    _, _, z_hi = _z_range(scene, positions, scene.max_diameter + shell)
    cut = n[2] < min(MAX_AXIS_CELLS, max(1, math.ceil((z_hi - lo[2]) / size[2])))
    wide = n[0] > 62 or n[1] > 62 or shell > 0.0
    return MAX_AXIS_CELLS if cut or wide else n[2]


class Simulation:
    """Event-driven simulation of a :class:`~granular.scene.Scene`.

    >>> sim = Simulation(scene)                               # doctest: +SKIP
    >>> sim.run(collisions_per_particle=100)                  # doctest: +SKIP
    >>> sim.positions, sim.velocities, sim.ledger             # doctest: +SKIP

    ``collisions`` are pair, wall and base impacts; per particle they count
    the impacts each particle takes part in, ``(2 pair + wall + base) / N``.

    A scene whose rule is a :class:`~granular.rough.RoughRule` keeps spins:
    ``spins`` gives the initial (N, 3) angular velocities (rad/s; zero if
    None), :attr:`spins` the current ones.  Any other scene keeps none.

    ``progress``: the set-up's progress bar (tqdm, after PROGRESS_DELAY
    seconds): None shows it on a terminal, True anywhere, False never.
    """

    def __init__(self, scene: Scene, *, neighbour_list="auto", spins=None, progress: bool | None = None,
                 _state: dict | None = None, _masses_from: str = "scene"):
        from granular_ext._loop import MAX_PARTICLES

        if not isinstance(scene, Scene):
            raise ValidationError("scene", type(scene).__name__, "a granular.Scene")
        if scene.n_particles > MAX_PARTICLES:
            raise ValidationError("species.count", scene.n_particles,
                                  f"at most {MAX_PARTICLES} particles in all (the event loop "
                                  "packs a particle index and an image code in 32 bits)")
        check_memory(scene)
        bar = _SetupProgress(progress, scene.n_particles)
        try:
            self._set_up(scene, neighbour_list, spins, bar, _state, _masses_from)
        finally:
            bar.close()

    def _set_up(self, scene, neighbour_list, spins, bar, _state, _masses_from):
        from granular_ext._loop import Engine

        from .rules import ConstantRestitution, overrides_in_python

        self.scene = scene
        self._digests = None
        masses = scene.masses
        if _state is not None:
            state_masses, self._digests = _check_state(scene, _state, _masses_from)
            P = np.asarray(_state["P"])
            positions, velocities = P[:, 0:3], P[:, 3:6]
        else:
            positions, velocities = scene.initial_state(check_overlaps=False)
        self._species = scene.species_of.astype(np.int32)
        self._radii = scene.radii
        self._masses = masses
        self.n_species = scene.n_species
        self.counts = scene.counts
        g = np.asarray(scene.gravity, dtype=float)
        self._gravity = g

        self.boundaries, kinds = _build_boundaries(scene)
        #: the ledger's kind names (KINDS, then each labelled boundary's label)
        self.kinds = kinds
        bpython = []
        for b in self.boundaries:
            b.kind_name     # (a ValidationError unless its kind is "wall" or "base": the loop indexes by it)
            b.attach(g)
            slow = overrides_in_python(b, ("predict", "contact"))
            bpython.append(slow)
            if slow:
                warnings.warn(f"{type(b).__name__} is a plain-Python Boundary: it runs on the event "
                              "loop through the generic path (slower; write it in Cython against "
                              "granular_ext/_boundaries.pxd for full speed)", PythonPathWarning,
                              stacklevel=3)
        r = scene.restitution
        rule = scene.rule if scene.rule is not None else ConstantRestitution(r.pair, r.wall, r.base)
        rule = copy.copy(rule)
        rule.attach(scene.n_particles, scene.n_species)
        rule_py = overrides_in_python(rule, ("restitution",))
        slow_rule, slow, inner = rule, rule_py, getattr(rule, "inner", None)
        if inner is None and getattr(rule, "needs_spin", False):     # (a RoughRule's normal rule)
            inner = getattr(rule, "normal", None)
        while not slow and inner is not None:      # (a Python rule wrapped in TCModel, ElasticBelow)
            slow_rule, slow = inner, overrides_in_python(inner, ("restitution",))
            inner = getattr(inner, "inner", None)
        tangential = getattr(rule, "tangential", None) if getattr(rule, "needs_spin", False) else None
        if not slow and tangential is not None and overrides_in_python(tangential, ("beta",)):
            warnings.warn(f"{type(tangential).__name__} is a plain-Python TangentialLaw: it runs on the "
                          "event loop through the generic path (slower; write it in Cython against "
                          "granular_ext/_tangential.pxd for full speed)", PythonPathWarning, stacklevel=2)
        if slow:
            warnings.warn(f"{type(slow_rule).__name__} is a plain-Python CollisionRule: it runs on the "
                          "event loop through the generic path (slower; write it in Cython against "
                          "granular_ext/_rules.pxd for full speed)", PythonPathWarning, stacklevel=3)
        self.rule = rule
        #: whether the particles carry spins (the rule is a RoughRule)
        self.has_spin = bool(getattr(rule, "needs_spin", False))
        if self.has_spin:
            from .rough import RoughRule
            if not isinstance(rule, RoughRule):
                raise ValidationError("scene.rule", _short(rule), "a granular.RoughRule (or subclass) "
                                      "where needs_spin is true: the event loop applies RoughRule's impacts")
        if spins is not None:
            if _state is not None:
                raise ValidationError("spins", _short(spins), "None when restoring a state (the state "
                                      "holds the spins)")
            spins = _check_spins(spins, scene.n_particles, self.has_spin)
        self.base = next((b for b in self.boundaries if b.kind_name == "base"), None)

        shell = self._choose_shell(scene, neighbour_list)
        if _state is not None and "shell" in _state:
            shell = float(np.asarray(_state["shell"]))
        self.shell = shell
        lo, size, n, periodic, box = grid = _grid(scene, positions, shell)
        span = _z_span(scene, positions, grid, shell)
        if _state is not None and "grid" in _state:      # the grid the state was made on
            lo = tuple(float(x) for x in np.asarray(_state["grid"]["lo"]))
            size = tuple(float(x) for x in np.asarray(_state["grid"]["size"]))
            n = tuple(int(x) for x in np.asarray(_state["grid"]["n"]))
            span = int(np.asarray(_state["grid"]["span"])) if "span" in _state["grid"] else n[2]
        self.grid = {"lo": lo, "size": size, "n": n, "periodic": periodic, "box": box, "span": span}
        st = scene.stabilisers
        self._engine = Engine(
            np.ascontiguousarray(positions, dtype=float), np.ascontiguousarray(velocities, dtype=float),
            self._radii, self._species, masses, g, self.boundaries, rule, rule_py, bpython,
            lo, size, n, periodic, box,
            float(st.wall_speed) if st.wall_speed is not None else 0.0,
            float(st.base_rest_speed) if st.base_rest_speed is not None else 0.0,
            scene.n_species, shell, n_ledger_rows=_ledger_rows(self.boundaries), spins=spins,
            cell_span=span if span != n[2] else None, progress=bar if bar.bar is not None else None)
        if _state is None:
            bar("overlap check", scene.n_particles, scene.n_particles)
            _check_placement(self._engine.first_overlap(_TOL))
        self.wall_seconds = 0.0
        self._ledger_origin = None
        if _state is None:
            self._engine.seed_rate_reference(_natural_event_rate(scene, velocities))
        else:
            own = ("rule", "wall_seconds", "grid", "shell", "scene_digest")     # (Python's keys)
            self._engine.set_state({k: v for k, v in _state.items() if k not in own})
            self._masses = state_masses
            if "rule" in _state and hasattr(self.rule, "set_state"):
                self.rule.set_state(_state["rule"])
            self.wall_seconds = float(_state.get("wall_seconds", 0.0))

    #: neighbour-list shell in units of the largest diameter
    SHELL = 0.7

    @classmethod
    def _choose_shell(cls, scene: Scene, neighbour_list) -> float:
        """Neighbour lists pay off in dense scenes (few, contiguous candidates
        per prediction), cell crossings in dilute ones (a vibrated bed) and in
        moderately dense ones.  "auto" takes lists for a box at packing
        fraction >= 0.35 (the crossover, measured with both modes side by
        side at N = 1 000 to 100 000: cells 13-35 % faster at 0.25 and 0.3,
        even at 0.35, lists 12-38 % faster from 0.4 on), if the box is
        3 x (diameter + shell) wide along each periodic axis; shell 0.7 d."""
        d = scene.max_diameter
        c = scene.container
        eta = scene.particle_volume / c.volume
        shell = cls.SHELL * d
        if neighbour_list is False or neighbour_list is None:
            return 0.0
        fits = c.lists_fit(d + shell)
        if neighbour_list is True:
            if not fits:
                raise ValidationError("neighbour_list", True,
                                      "only for a Box at least 3 x (diameter + shell) wide along "
                                      "each periodic axis")
            return shell
        if neighbour_list != "auto":
            raise ValidationError("neighbour_list", neighbour_list, '"auto", True or False')
        if fits and eta >= 0.35:
            return shell
        return 0.0

    # ---------------------------------------------------------------- running
    def run(self, events: int | None = None, time: float | None = None,
            collisions_per_particle: float | None = None, callback=None) -> RunStats:
        """Advance until ``events`` more events, ``time`` more simulated
        seconds, or ``collisions_per_particle`` more collisions per particle,
        whichever comes first.  With ``time`` the run stops exactly at the
        requested time.  ``callback(sim)`` is called between chunks of
        events (progress bars, checkpoints)."""
        if events is None and time is None and collisions_per_particle is None:
            raise ValidationError("run()", None, "at least one of events, time, collisions_per_particle")
        if events is not None and not (isinstance(events, numbers.Integral)
                                       and not isinstance(events, (bool, np.bool_)) and events >= 0):
            raise ValidationError("events", _short(events),
                                  "an integer >= 0 (int or NumPy integer, not bool)")
        for name, v in (("time", time), ("collisions_per_particle", collisions_per_particle)):
            if v is not None and not (isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))
                                      and math.isfinite(v) and v >= 0):
                raise ValidationError(name, _short(v),
                                      "a finite real number >= 0 (not bool, str or array)")
        if callback is not None and not callable(callback):
            raise ValidationError("callback", _short(callback),
                                  "None or a callable taking the simulation")
        # (Python numbers: a NumPy float32 would round the end time to float32)
        time = float(time) if time is not None else None
        if collisions_per_particle is not None:
            collisions_per_particle = float(collisions_per_particle)
        eng = self._engine
        t_end = eng.t_now + time if time is not None else math.inf
        ev_left = int(events) if events is not None else -1
        coll_left = (int(round(collisions_per_particle * eng.N))
                     if collisions_per_particle is not None else -1)
        c_start = self._coll_count()
        i_start = self._impacts()
        e_start = eng.n_events
        t_start = eng.t_now
        w0 = _time.perf_counter()
        while True:
            chunk = CHUNK_EVENTS if ev_left < 0 else min(CHUNK_EVENTS, ev_left)
            c_before = self._coll_count()
            cl = -1 if coll_left < 0 else max(0, coll_left - (c_before - c_start))
            status, done = eng.run(chunk, t_end, cl)
            if status != 0:
                self.wall_seconds += _time.perf_counter() - w0
                self._raise_collapse(status)
            if ev_left >= 0:
                ev_left -= done
            if callback is not None:
                callback(self)
            finished = (
                done < chunk
                or ev_left == 0
                or (coll_left >= 0 and self._coll_count() - c_start >= coll_left)
                or eng.t_now >= t_end
            )
            if finished:
                break
        w = _time.perf_counter() - w0
        self.wall_seconds += w
        return RunStats(int(eng.n_events - e_start), int(self._impacts() - i_start),
                        float(eng.t_now - t_start), w)

    def _impacts(self) -> int:
        e = self._engine
        return e.n_pair + e.n_wall + e.n_base

    def _coll_count(self) -> int:
        e = self._engine
        return 2 * e.n_pair + e.n_wall + e.n_base

    def _raise_collapse(self, status: int):
        eng = self._engine
        recent = Counter(eng.recent_particles()).most_common(6)
        who = ", ".join(f"{p} (species {self._species[p] + 1}, {n} of the last 256 events)"
                        for p, n in recent)
        what = {1: "a run of simultaneous zero-time events",
                2: f"an event rate more than {eng.rate_factor:g} times its lowest so far or the "
                   "scene's own (N x the largest of the drive frequency, rms speed / diameter and "
                   "sqrt(g / diameter))",
                3: "an inelastic impact at a normal speed below 1e-12 of the speeds involved "
                   "(an approach worn down by a sequence of inelastic impacts, or a sphere sliding "
                   "along a wall or riding a base with no stabiliser to lift it off)"}[status]
        raise CollapseError(
            f"simulation collapsed at t = {eng.t_now!r} s: {what} (inelastic collapse, a sphere "
            f"trapped against a boundary, or a row of touching spheres with no room to move). Particles involved: {who}. Remedies: enable or raise the "
            "stabilisers (Stabilisers(wall_speed=..., base_rest_speed=...)), use the TC model "
            "(granular.TCModel(rule, contact_time)) or a restitution threshold "
            "(granular.ElasticBelow(rule, speed)), or raise the restitution coefficients.",
            time=eng.t_now, particles=[p for p, _ in recent])

    # ------------------------------------------------------------------ state
    @property
    def n_particles(self) -> int:
        return self._engine.N

    @property
    def time(self) -> float:
        return float(self._engine.t_now)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) positions at the current time (a copy)."""
        return self._engine.positions()

    @property
    def velocities(self) -> np.ndarray:
        """(N, 3) velocities at the current time (a copy)."""
        return self._engine.velocities()

    @property
    def species(self) -> np.ndarray:
        """(N,) int32 species index per particle (a copy)."""
        return self._species.copy()

    @property
    def radii(self) -> np.ndarray:
        """(N,) particle radii (m, a copy)."""
        return self._radii.copy()

    @property
    def masses(self) -> np.ndarray:
        """(N,) particle masses (kg, a copy): the scene's, or the restored state's."""
        return self._masses.copy()

    @property
    def gravity(self) -> np.ndarray:
        """(3,) gravitational acceleration (m/s^2, a copy)."""
        return self._gravity.copy()

    @property
    def base_height(self) -> float:
        """The base's height now (m): 0 without a base, NaN for a base that
        has no ``height(t)`` (a user's Boundary of kind "base" need not)."""
        return self._base_value("height")

    @property
    def base_velocity(self) -> float:
        """The base's velocity now (m/s): 0 without a base, NaN for a base
        without ``velocity(t)``."""
        return self._base_value("velocity")

    def _base_value(self, name):
        if self.base is None:
            return 0.0
        f = getattr(self.base, name, None)
        return float(f(self.time)) if callable(f) else float("nan")

    @property
    def base_phase(self) -> float:
        """Fraction of the base's period at the current time (0 without a drive)."""
        b = self.scene.base
        return 0.0 if b is None else b.phase_at(self.time)

    @property
    def spins(self) -> np.ndarray | None:
        """(N, 3) angular velocities (rad/s, a copy, the user's particle
        order) of rough spheres; None for smooth ones.  Spins change only at
        impacts."""
        return self._engine.spin_array()

    @property
    def inertia_factors(self) -> np.ndarray | None:
        """(S,) the factor q per species of the moment of inertia I = q m r^2
        (the RoughRule's ``inertia``); None for smooth spheres."""
        return self._engine.inertia_factors()

    @property
    def moments_of_inertia(self) -> np.ndarray | None:
        """(N,) I = q m r^2 per particle (kg m^2); None for smooth spheres."""
        q = self.inertia_factors
        return None if q is None else q[self._species] * self._masses * self._radii ** 2

    def kinetic_energy(self) -> float:
        """Translational kinetic energy (J); :meth:`rotational_energy` is the rest."""
        v = self.velocities
        return float(0.5 * np.sum(self._masses * np.einsum("ij,ij->i", v, v)))

    def rotational_energy(self) -> float:
        """sum I w^2 / 2 (J); 0 for smooth spheres."""
        w = self.spins
        if w is None:
            return 0.0
        return float(0.5 * np.sum(self.moments_of_inertia * np.einsum("ij,ij->i", w, w)))

    def potential_energy(self) -> float:
        """-sum m g . x (J); zero without gravity."""
        return float(-np.sum(self._masses * (self.positions @ self._gravity)))

    @property
    def ledger(self) -> Ledger:
        count, energy = self._engine.ledger_arrays()
        rotation = None
        if self.has_spin:           # (the engine's energies are the translational parts)
            rotation = self._engine.rotation_ledger()
            energy = energy + rotation
        led = Ledger(count, energy, self.time, tuple(self.counts), self.kinds, rotation)
        return led - self._ledger_origin if self._ledger_origin is not None else led

    def ledger_reset(self) -> None:
        """Make :attr:`ledger` count from now on."""
        self._ledger_origin = None
        self._ledger_origin = self.ledger

    @property
    def counters(self) -> dict:
        c = self._engine.counters()
        c["wall_seconds"] = self.wall_seconds
        c["simulated_time"] = self.time
        c["events_per_s"] = c["events"] / self.wall_seconds if self.wall_seconds > 0 else float("nan")
        c["collisions_per_s"] = c["collisions"] / self.wall_seconds if self.wall_seconds > 0 else float("nan")
        return c

    @property
    def collisions_per_particle(self) -> float:
        return self._coll_count() / max(1, self._engine.N)

    def get_state(self) -> dict:
        """Everything needed to continue this run bit for bit (NumPy arrays),
        and a digest of each part of the scene (checked by :meth:`from_state`)."""
        st = self._engine.get_state()
        if hasattr(self.rule, "get_state"):
            st["rule"] = self.rule.get_state()
        st["wall_seconds"] = np.array(self.wall_seconds)
        st["shell"] = np.array(self.shell)
        st["grid"] = {"lo": np.array(self.grid["lo"], dtype=float),
                      "size": np.array(self.grid["size"], dtype=float),
                      "n": np.array(self.grid["n"], dtype=np.int64),
                      "span": np.array(self.grid["span"], dtype=np.int64)}
        if self._digests is None:
            self._digests = _scene_digests(self.scene)
        if self._digests is not None:       # (bytes: HDF5 stores them as they are)
            st["scene_digest"] = {k: np.array(v.encode()) for k, v in self._digests.items()}
        return st

    @classmethod
    def from_state(cls, scene: Scene, state: dict, *, masses: str = "scene") -> "Simulation":
        """Rebuild a simulation of ``scene`` at a state from :meth:`get_state`.

        Raises :class:`~granular.errors.ValidationError` if the state belongs
        to another scene or is corrupt: its particle count, species, radii or
        masses differ, a particle lies outside the container, a number is not
        finite, or the digests it records of the scene's parts (all but the
        initial condition) differ.  ``masses="state"`` keeps masses set per
        particle in the state instead of requiring the scene's."""
        return cls(scene, _state=state, _masses_from=masses)

    # --------------------------------------------------------------- checking
    def check(self, tolerance: float = 1e-9) -> None:
        """Raise AssertionError if a pair overlaps by more than ``tolerance``
        times its contact distance (periodic axes wrapped), a sphere is
        outside a boundary (at the current time, for a boundary whose
        ``inside(positions, radii, t)`` takes it), a coordinate is not finite,
        or the event calendar is not the one its candidate events define."""
        x = self.positions
        r = self._radii
        if not np.all(np.isfinite(x)) or not np.all(np.isfinite(self.velocities)):
            raise AssertionError("non-finite positions or velocities")
        pairs, dist, sigma = _overlapping_pairs(x, r, self.scene._periodic_lengths(), tolerance)
        if len(pairs):
            k = int(np.argmax(sigma - dist))
            i, j = pairs[k]
            raise AssertionError(f"particles {i} and {j} overlap: distance {dist[k]!r} < "
                                 f"contact {sigma[k]!r} at t = {self.time!r}")
        pos = self.positions
        for b in self.boundaries:
            base = b.kind_name == "base"
            if base and hasattr(b, "height"):
                bad = pos[:, 2] - r < b.height(self.time) - tolerance * 2 * r
            elif _inside_takes_time(b):
                bad = ~np.asarray(b.inside(pos, r * (1 - tolerance), self.time))
            else:
                bad = ~np.asarray(b.inside(pos, r * (1 - tolerance)))
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                raise AssertionError(f"particle {i} at {pos[i]} is outside {b!r} at t = {self.time!r}")
        if not self._engine.check_calendar():
            raise AssertionError(f"the event calendar disagrees with its candidates at t = {self.time!r}")

    def __repr__(self) -> str:
        return (f"Simulation(N={self.n_particles}, species={self.counts}, t={self.time:.6g} s, "
                f"events={self._engine.n_events})")
