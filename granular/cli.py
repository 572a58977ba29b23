"""The ``granular`` command line::

    granular run scene.toml -o run.h5 [--equilibrate N] [--sample N] [--sample-every N]
                                      [--equilibrate-time S] [--sample-time S] [--sample-every-time S]
                                      [--snapshots-every N] [--seed K] [--checkpoint] [--no-progress]
    granular info run.h5
    granular plot run.h5 -o DIR
    granular scene paper [--n1 525 --n2 270 ...] -o scene.toml
    granular bench [...]            (forwarded to granular.bench:main)
    granular resume CKPT -o run.h5  (continue a run stopped by a signal)

Other modules add sub-commands through :data:`SUBCOMMANDS`: each maps a
command name to a module exposing ``add_parser(subparsers)``; the parser it
returns (or creates) should set ``func`` via ``set_defaults(func=...)`` or
the module should expose ``run(args)``.  A module that cannot be imported is
simply not listed.

Errors derived from :class:`granular.errors.GranularError` are printed as
one line on stderr (no traceback) and give exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import re
import sys

from .errors import GranularError, one_line

__all__ = ["main", "build_parser", "SUBCOMMANDS"]

# sub-command name -> module exposing add_parser(subparsers) (and optionally run(args))
SUBCOMMANDS = {
    "render": "granular.render_cli",
    "reproduce": "granular.reproduce",
    "sweep": "granular.sweep",
}


def _version():
    from . import __version__
    return __version__


# --------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------

def _add_run(sub):
    p = sub.add_parser("run", help="simulate a scene with the paper's protocol, write an HDF5 run file",
                       description="Equilibrate, sample every few collisions per particle, write run.h5. "
                                   "Amounts are in collisions per particle (or seconds with --*-time).")
    p.add_argument("scene", help="scene TOML file (see `granular scene paper`)")
    p.add_argument("-o", "--output", required=True, help="HDF5 run file to write")
    p.add_argument("--equilibrate", type=float, default=5000.0, metavar="C",
                   help="equilibration, collisions per particle (default 5000)")
    p.add_argument("--sample", type=float, default=24000.0, metavar="C",
                   help="sampling length, collisions per particle (default 24000)")
    p.add_argument("--sample-every", type=float, default=10.0, metavar="C",
                   help="sampling interval, collisions per particle (default 10)")
    p.add_argument("--equilibrate-time", type=float, metavar="S", help="equilibration in simulated seconds")
    p.add_argument("--sample-time", type=float, metavar="S", help="sampling length in simulated seconds")
    p.add_argument("--sample-every-time", type=float, metavar="S",
                   help="sampling interval in simulated seconds")
    p.add_argument("--snapshots-every", type=float, metavar="C",
                   help="store a snapshot every C (unit of --sample-every) of sampling")
    p.add_argument("--seed", type=int, help="override the scene's initial seed")
    p.add_argument("--r-bins", type=int, default=20, help="radial bins (default 20)")
    p.add_argument("--z-bins", type=int, default=60, help="height bins (default 60)")
    p.add_argument("--z-max", type=float, help="top of the grid in m (default 30 diameters above its bottom, "
                                                   "the base's lowest point)")
    p.add_argument("--checkpoint", action="store_true", help="store the final state for a restart")
    p.add_argument("--checkpoint-file", metavar="CKPT",
                   help="write a restart file every --checkpoint-every seconds and on SIGINT/SIGTERM "
                        "(then continue with `granular resume CKPT -o run.h5`)")
    p.add_argument("--checkpoint-every", type=float, default=300.0, metavar="S",
                   help="wall seconds between checkpoints (default 300)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)
    return p


def _add_resume(sub):
    p = sub.add_parser("resume", help="continue an interrupted `granular run` from its checkpoint",
                       description="Continue a run from the file given to --checkpoint-file, bit for "
                                   "bit as if it had not stopped, and write the HDF5 run file.")
    p.add_argument("checkpoint", help="checkpoint file")
    p.add_argument("-o", "--output", required=True, help="HDF5 run file to write")
    p.add_argument("--checkpoint-every", type=float, default=300.0, metavar="S")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_resume)
    return p


@contextlib.contextmanager
def _interrupts_deferred():
    """SIGINT / SIGTERM held while a finished run is written (a Ctrl-C then
    would lose it): one that arrives meanwhile is raised as
    KeyboardInterrupt once the file is whole.  (Main thread only; elsewhere
    a no-op.)"""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    old = {sig: signal.signal(sig, lambda signum, frame: got.append(signum))
           for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if got:
        raise KeyboardInterrupt


def _write_results(path, results, **kwargs):
    """Write the run file (a Ctrl-C meanwhile waits until it is whole); if
    ``path`` fails after all, the finished run goes to a rescue file
    (granular.io.write_run_or_rescue) and the exit status is 1."""
    from .io import write_run_or_rescue

    with _interrupts_deferred():
        written, error = write_run_or_rescue(path, results, **kwargs)
    if error is not None:
        print(f"granular: error: could not write {path} ({type(error).__name__}: {error}); "
              f"the run was saved to {written} instead", file=sys.stderr)
        return written, 1
    return written, 0


def _check_checkpoint_every(seconds):
    from .errors import ValidationError

    if not (math.isfinite(seconds) and seconds > 0):
        raise ValidationError("--checkpoint-every", seconds, "a positive finite number of wall seconds")


def _warnings_for_the_command_line():
    """granular's warnings inside the block given again with the command's
    flags where they suggest library arguments (an OutsideGridWarning's
    ``grid=Grid.from_scene(scene, z_max=...)`` reads ``--z-max``)."""
    from .errors import restated_warnings

    def flags(text):
        return re.sub(r"grid=Grid\.from_scene\(scene, ([^)]*)\)",
                      lambda m: " ".join("--" + a.strip().replace("_", "-").replace("=", " ")
                                         for a in m.group(1).split(",")), text)
    return restated_warnings(flags)


def cmd_resume(args):
    from .checkpoint import Interrupted
    from .io import check_output_path
    from .sampling import TqdmProgress, resume_sampling

    check_output_path(args.output, "--output")
    _check_checkpoint_every(args.checkpoint_every)
    progress = None if args.no_progress else TqdmProgress(file=sys.stderr)
    try:
        with _warnings_for_the_command_line():
            results, sim = resume_sampling(args.checkpoint, progress=progress,
                                           checkpoint_every=args.checkpoint_every)
    except Interrupted as e:
        print(f"granular: {e}", file=sys.stderr)
        return 130
    finally:
        if progress is not None:
            progress.close()
    written, rc = _write_results(args.output, results)
    print(f"wrote {written}: {results.n_samples} samples over {results.elapsed:.4g} s simulated")
    return rc


def cmd_run(args):
    import attrs

    from .errors import ValidationError
    from .io import check_output_path, read_scene_file
    from .observables import Grid
    from .sampling import Protocol, TqdmProgress, sample_run
    from .simulation import Simulation

    # (everything a long run could fail on at its end is checked first)
    check_output_path(args.output, "--output")
    if args.checkpoint_file is not None:
        check_output_path(args.checkpoint_file, "--checkpoint-file")
    _check_checkpoint_every(args.checkpoint_every)
    if args.snapshots_every is not None and not (math.isfinite(args.snapshots_every)
                                                 and args.snapshots_every > 0):
        raise ValidationError("--snapshots-every", args.snapshots_every,
                              "a positive finite number (in the unit of --sample-every)")
    scene = read_scene_file(args.scene)
    if args.seed is not None:
        if "seed" not in attrs.fields_dict(type(scene.initial)):
            raise ValidationError("--seed", args.seed,
                                  f"only for a scene with a random initial state; this scene's is "
                                  f"{type(scene.initial).__name__}, which has no seed")
        scene = scene.evolve(initial=attrs.evolve(scene.initial, seed=args.seed))
    try:
        protocol = Protocol(equilibrate=args.equilibrate, sample_every=args.sample_every, sample=args.sample,
                            equilibrate_time=args.equilibrate_time, sample_every_time=args.sample_every_time,
                            sample_time=args.sample_time)
    except ValidationError as e:
        from .sweep import protocol_flag_error

        raise protocol_flag_error(e) from None
    grid = Grid.from_scene(scene, r_bins=args.r_bins, z_bins=args.z_bins, z_max=args.z_max)
    sim = Simulation(scene)
    progress = None if args.no_progress else TqdmProgress(file=sys.stderr)
    from .checkpoint import Interrupted
    try:
        with _warnings_for_the_command_line():
            results = sample_run(sim, protocol, grid, progress=progress, snapshot_every=args.snapshots_every,
                                 scene=scene, checkpoint=args.checkpoint_file,
                                 checkpoint_every=args.checkpoint_every)
    except Interrupted as e:
        print(f"granular: {e}; continue with `granular resume {args.checkpoint_file} -o {args.output}`",
              file=sys.stderr)
        return 130
    finally:
        if progress is not None:
            progress.close()
    checkpoint = None
    if args.checkpoint:
        try:
            checkpoint = sim.get_state()
        except Exception as e:  # noqa: BLE001 - the results are still worth writing
            print(f"granular: warning: no checkpoint stored ({type(e).__name__}: {e})", file=sys.stderr)
    written, rc = _write_results(args.output, results, checkpoint=checkpoint)
    c = results.counters
    print(f"wrote {written}: {results.n_samples} samples over {results.elapsed:.4g} s simulated, "
          f"{c.get('events', 0)} events ({c.get('events_per_s', float('nan')):.3g} events/s)")
    return rc


# --------------------------------------------------------------------------
# info
# --------------------------------------------------------------------------

def _scene_summary(toml_text):
    """The stored scene's lines of `granular info`; one line saying why if
    the stored TOML cannot be read (the rest of the summary still prints)."""
    if not toml_text:
        return ["scene: (not stored)"]
    try:
        return _scene_lines(toml_text)
    except Exception as e:      # (a damaged file's scene: TOMLDecodeError, odd types)
        why = one_line(e)
        return [f"scene: (the stored scene TOML is unreadable: {type(e).__name__}: {why})"]


def _scene_lines(toml_text):
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover
        import tomli as tomllib
    d = tomllib.loads(toml_text)
    lines = []
    for s in d.get("species", []):
        mass = f"mass {s['mass']:.4g} kg" if "mass" in s else (
            f"density {s['density']:.4g} kg/m^3" if "density" in s else "")
        lines.append(f"  species {s.get('name', '?')}: {s.get('count', '?')} x d = "
                     f"{float(s.get('diameter', float('nan'))) * 1e3:.4g} mm, {mass}")
    cont = d.get("container", {})
    if cont:
        desc = ", ".join(f"{k} = {v}" for k, v in cont.items() if k != "type")
        lines.append(f"  container: {cont.get('type', '?')} ({desc})")
    base = d.get("base")
    if isinstance(base, dict):
        desc = ", ".join(f"{k} = {v}" for k, v in base.items() if k != "type")
        lines.append(f"  base: {base.get('type', '?')} ({desc})")
    rest = d.get("restitution")
    if isinstance(rest, dict):
        lines.append(f"  restitution: pair {rest.get('pair')}, wall {rest.get('wall')}, "
                     f"base {rest.get('base')}")
    if "gravity" in d:
        lines.append(f"  gravity: {d['gravity']}")
    return ["scene:"] + lines


def _fmt(v, e=None, scale=1.0, unit=""):
    if v is None or not math.isfinite(v):
        return "n/a"
    s = f"{v * scale:.4g}"
    if e is not None and math.isfinite(e):
        s += f" ± {e * scale:.2g}"
    return s + (f" {unit}" if unit else "")


def _add_info(sub):
    p = sub.add_parser("info", help="summarise a run file (scene, counters, ledger, observables)")
    p.add_argument("run", help="HDF5 run file")
    p.set_defaults(func=cmd_info)
    return p


def cmd_info(args):
    from .io import read_run
    from .observables import KINDS
    from .plots import collision_table_text

    rf = read_run(args.run)
    r = rf.results
    out = [f"{rf.path}: granular run file (format {rf.format_version}, written by granular "
           f"{rf.granular_version}, {rf.created})"]
    out.append(f"seed: {rf.seed}")
    out += _scene_summary(rf.scene_toml)
    if r.protocol is not None:
        p = r.protocol
        out.append("protocol: equilibrate {0[0]:g} {0[1]}, sample {1[0]:g} {1[1]} every {2[0]:g} {2[1]}".format(
            p.phase("equilibrate"), p.phase("sample"), p.phase("sample_every")))
    out.append(f"sampling: {r.n_samples} samples over {r.elapsed:.6g} s simulated")
    g = r.grid
    if g.kind == "cylinder":
        out.append(f"grid: cylinder R = {g.radius * 1e3:.4g} mm, {g.r_bins} x {g.z_bins} bins, "
                   f"z in [{g.z_min * 1e3 + 0.0:.4g}, {g.z_max * 1e3 + 0.0:.4g}] mm")
    else:
        out.append(f"grid: slab area {g.area:.4g} m^2, {g.z_bins} bins, z in [{g.z_min + 0.0:.4g}, {g.z_max + 0.0:.4g}] m")
    if r.counters:
        out.append("counters:")
        for k, v in r.counters.items():
            out.append(f"  {k}: {v:.6g}" if isinstance(v, float) else f"  {k}: {v}")
    if r.ledger is not None:
        led = r.ledger
        out.append(f"ledger (sampling phase, {led.time:.6g} s):")
        out.append("  kind               species partner        count    <Delta E> (J)")
        S = led.n_species
        for k in range(len(KINDS)):
            for a in range(S):
                for b in range(S):
                    c = int(led.count[k, a, b])
                    if c:
                        out.append(f"  {KINDS[k]:<18} {a + 1:>7} {b + 1:>7} {c:>12d}    "
                                   f"{led.energy[k, a, b] / c: .4e}")
    if "rate" in r:
        out.append("")
        out.append(collision_table_text(r, fmt="text").rstrip())
    out.append("")
    out.append("observables:")
    for a in range(r.n_species):
        s = r.species[a]
        out.append(f"  species {s.name} (n = {s.count}, d = {s.diameter * 1e3:.4g} mm, m = {s.mass:.4g} kg):")
        if "T" in r:
            T, E = r.mean("T")[a], r.stderr("T")[a]
            out.append("    T_x, T_y, T_z, T = " + ", ".join(_fmt(T[k], E[k], 1e6) for k in range(4)) + " uJ")
        if "eta_z" in r:
            fit = r.eq9(a)
            if fit.ok:
                out.append(f"    Eq. 9 T = {_fmt(fit.temperature, fit.temperature_stderr, 1e6, 'uJ')} "
                           f"(window {fit.window[0] * 1e3:.4g}-{fit.window[1] * 1e3:.4g} mm, "
                           f"{fit.n_points} bins)")
            else:
                out.append(f"    Eq. 9: no fit ({fit.reason})")
        if "psi" in r and r.grid.kind == "cylinder":
            rc = r.roll_centre(a)
            out.append(f"    roll centre: r = {_fmt(rc.r, None, 1e3, 'mm')}, z = {_fmt(rc.z, None, 1e3, 'mm')}")
        if "mean_energy" in r:
            from .observables import BASE, PAIR, WALL
            parts = []
            for name, kind in (("wall", WALL), ("base", BASE)):
                m, e = r.energy_change(kind, a)
                parts.append(f"{name} {_fmt(m, e, 1e6)}")
            for b in range(r.n_species):
                m, e = r.energy_change(PAIR, a, b)
                th = ""
                if r.restitution_pair is not None:
                    th = f" (Eq. 7: {_fmt(r.eq7(a, b), None, 1e6)})"
                parts.append(f"with {r.species[b].name} {_fmt(m, e, 1e6)}{th}")
            out.append("    <Delta E> per collision (uJ): " + "; ".join(parts))
    print("\n".join(out))
    return 0


# --------------------------------------------------------------------------
# plot
# --------------------------------------------------------------------------

def _add_plot(sub):
    p = sub.add_parser("plot", help="write every figure of a run file as PNG")
    p.add_argument("run", help="HDF5 run file")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=cmd_plot)
    return p


def cmd_plot(args):
    from .io import check_output_dir, read_run
    from .plots import plot_all

    check_output_dir(args.output, field="--output", what="a directory for the figures")
    rf = read_run(args.run)
    paths = plot_all(rf, args.output)
    for path in paths:
        print(path)
    return 0


# --------------------------------------------------------------------------
# scene
# --------------------------------------------------------------------------

def _add_scene(sub):
    p = sub.add_parser("scene", help="write a scene TOML file")
    kinds = p.add_subparsers(dest="scene_kind", metavar="KIND", required=True)
    q = kinds.add_parser("paper", help="the paper's system (Krouskop & Talbot Sec. II / III A)")
    q.add_argument("-o", "--output", required=True, help="scene TOML file to write")
    q.add_argument("--n1", type=int, default=525, help="particles of component 1 (default 525)")
    q.add_argument("--n2", type=int, default=270, help="particles of component 2 (default 270)")
    q.add_argument("--size-ratio", type=float, default=0.8, help="d2/d1 (default 0.8)")
    q.add_argument("--mass-ratio", type=float, default=0.512, help="m2/m1 (default 0.512)")
    q.add_argument("--d1", type=float, default=5e-3, help="diameter of component 1, m (default 5e-3)")
    q.add_argument("--density1", type=float, default=2500.0, help="density of component 1 (kg/m^3)")
    q.add_argument("--radius", type=float, default=0.0725, help="cylinder radius, m (default 0.0725)")
    q.add_argument("--frequency", type=float, default=50.0, help="drive frequency, Hz (default 50)")
    q.add_argument("--amplitude", type=float, default=1.74e-3, help="drive amplitude, m (default 1.74e-3)")
    q.add_argument("--c", type=float, default=0.91, help="pair restitution (default 0.91)")
    q.add_argument("--c-wall", type=float, default=0.68, help="wall restitution (default 0.68)")
    q.add_argument("--c-base", type=float, default=0.88, help="base restitution (default 0.88)")
    q.add_argument("--drive", choices=("sawtooth", "sinusoidal"), default="sawtooth")
    q.add_argument("--seed", type=int, default=0, help="seed of the random initial placement")
    p.set_defaults(func=cmd_scene)
    return p


# the flags of `granular scene paper` that set each field paper_scene checks
# (the field's prefix up to the first "[": Restitution.pair[0][1] -> --c)
_SCENE_FLAGS = {
    "Species.count": ("n1", "n2"),
    "Species.diameter": ("d1",),
    "Species.density": ("density1",),
    "size_ratio": ("size_ratio",),
    "mass_ratio": ("mass_ratio",),
    "container.radius": ("radius",),
    "SawtoothDrive.amplitude": ("amplitude",),
    "SinusoidalDrive.amplitude": ("amplitude",),
    "SawtoothDrive.frequency": ("frequency",),
    "SinusoidalDrive.frequency": ("frequency",),
    "Restitution.pair": ("c",),
    "Restitution.wall": ("c_wall",),
    "Restitution.base": ("c_base",),
    "RandomInitial.seed": ("seed",),
}


def _as_flag_error(error, args):
    """``error`` (a ValidationError of paper_scene) restated for the flag that
    set the field, e.g. ``--n1 = -5`` for ``Species.count = -5``; ``error``
    itself where no flag set the field alone (a derived value, say)."""
    from .errors import ValidationError

    def same(a, b):
        return a == b or (isinstance(a, float) and isinstance(b, float) and a != a and b != b)

    # the flags whose value the field has (--n1 or --n2; not --d1 for the
    # second species' diameter, which is size_ratio * d1)
    dests = [d for d in _SCENE_FLAGS.get(error.field.split("[")[0], ()) if same(getattr(args, d), error.value)]
    if not dests:
        return error
    return error.renamed(" / ".join("--" + d.replace("_", "-") for d in dests))


def cmd_scene(args):
    from .errors import ValidationError
    from .io import check_output_path
    from .scene import paper_scene

    check_output_path(args.output, "--output")
    try:
        scene = paper_scene(n1=args.n1, n2=args.n2, size_ratio=args.size_ratio, mass_ratio=args.mass_ratio,
                            d1=args.d1, density1=args.density1, radius=args.radius,
                            frequency=args.frequency, amplitude=args.amplitude, c=args.c,
                            c_wall=args.c_wall, c_base=args.c_base, drive=args.drive, seed=args.seed)
    except ValidationError as e:
        raise _as_flag_error(e, args) from None
    scene.to_toml(args.output)
    print(f"wrote {args.output}: {scene.n_particles} particles")
    return 0


# --------------------------------------------------------------------------
# bench (forwarded)
# --------------------------------------------------------------------------

def _add_bench(sub):
    p = sub.add_parser("bench", help="benchmark the event loop (arguments go to granular.bench)",
                       add_help=False)
    p.add_argument("bench_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=cmd_bench)
    return p


def cmd_bench(args):
    return _forward_bench(list(args.bench_args))


def _forward_bench(argv):
    try:
        bench = importlib.import_module("granular.bench")
    except ModuleNotFoundError as e:
        if e.name in ("granular.bench",):
            raise GranularError("granular bench is not available (granular.bench is missing)") from None
        raise
    rc = bench.main(argv)
    return 0 if rc is None else int(rc)


# --------------------------------------------------------------------------
# parser and main
# --------------------------------------------------------------------------

def _load_plugins(sub):
    for name, modname in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(modname)
        except ImportError:
            continue
        add = getattr(mod, "add_parser", None)
        if add is None:
            continue
        p = add(sub)
        if p is None:
            p = sub.choices.get(name)
        if p is not None and p.get_default("func") is None and hasattr(mod, "run"):
            p.set_defaults(func=mod.run)


def build_parser():
    parser = argparse.ArgumentParser(
        prog="granular",
        description="Event-driven MD of vibrofluidised granular mixtures (Krouskop & Talbot).")
    parser.add_argument("--version", action="version", version=f"granular {_version()}")
    parser.add_argument("--traceback", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_run(sub)
    _add_resume(sub)
    _add_info(sub)
    _add_plot(sub)
    _add_scene(sub)
    _add_bench(sub)
    _load_plugins(sub)
    return parser


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    traceback = "--traceback" in argv
    try:
        # `bench` forwards everything after it untouched (including -h)
        rest = [a for a in argv if a != "--traceback"]
        if rest and rest[0] == "bench":
            return _forward_bench(rest[1:])
        parser = build_parser()
        args = parser.parse_args(rest)
        if getattr(args, "func", None) is None:
            parser.print_help()
            return 0 if args.command is None else 2
        rc = args.func(args)
        return 0 if rc is None else int(rc)
    except (GranularError, OSError) as e:
        # (OSError: a missing file, a directory given as a file, no permission)
        if traceback:
            raise
        print(f"granular: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("granular: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
