"""``python -m pipeline bench``: time our engine on a consolidated periodic packing (and LAMMPS on it).

Scene (the paper's grading and contact law, configs/paper.yaml unless --config):
  * N = 4000 (the paper's size): the consolidated packing results/<name>/consolidation.nc when present;
  * N = 4000 k^2 (16000, 64000, 256000, ...): that 4000-disc packing tiled k x k periodically
    (:func:`tile_state`: the same periodic medium, contacts and tangential springs copied);
  * any other N (e.g. 1000): packed and consolidated at N with the project's packing and
    consolidation stages (slow: minutes), cached in ~/.cache/dem-bench/ ($XDG_CACHE_HOME) for later runs,
    under a name that carries a hash of the config and of those stages' code (a change makes a new one;
    :func:`prune_bench_cache` deletes all but the most recently used ones).
Particles are then renumbered along a Morton curve (:func:`pipeline.dem.space.spatial_order`) so
that neighbours are close in memory (``--no-sort`` keeps the stage's order).

Load: the biaxial stage's control (stages/biaxial.py): axis 2 (y) strain-controlled at the paper's
rate, axis 1 servo on sigma11 = the confining stress. ``--warmup`` steps first (numba compilation
and cache warm-up excluded from the timing), then ``--steps`` timed steps in one engine block.
Peak memory: ru_maxrss of the process (everything: Python, numba, the scene) and the engine's own
arrays (``engine_bytes``).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import resource
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _at_least(lowest, kind=int):
    """An argparse type: a whole number >= ``lowest``, or (``kind`` float) a finite number > ``lowest``; else
    argparse exits with 2."""
    import argparse

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'a whole number' if kind is int else 'a number'}") \
                from None
        if kind is float and not (lowest < value < float("inf")):
            raise argparse.ArgumentTypeError(f"{text} must be a finite number > {lowest:g}")
        if kind is int and value < lowest:
            raise argparse.ArgumentTypeError(f"{text} must be at least {lowest}")
        return value
    return parse


def add_arguments(parser) -> None:
    from pipeline.cli import OnceOption  # stdlib only at import: no cycle
    parser.add_argument("--particles", type=_at_least(16), default=4000, help="number of discs N (default 4000)")
    parser.add_argument("--steps", type=_at_least(1), default=2000, help="timed steps (default 2000)")
    parser.add_argument("--warmup", type=_at_least(0), default=200, help="untimed steps first (default 200)")
    parser.add_argument("--threads", type=_at_least(1), default=1, help="numba threads (default 1)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--vs-lammps", action="store_true", help="also run the scene in LAMMPS (1 process)")
    parser.add_argument("--config", default=str(ROOT / "configs" / "paper.yaml"), action=OnceOption,
                        help="config (paper)")
    parser.add_argument("--packing", default=None,
                        help="consolidation.nc to start from (default results/<config name>/consolidation.nc)")
    parser.add_argument("--no-sort", action="store_true",
                        help="keep the particle order of the packing (the packing stage's numbering: placement order "
                             "below packing.morton_numbering_min_particles discs, a Morton curve's from there on)")
    parser.add_argument("--skin", type=_at_least(0.0, float), default=None, metavar="RATIO",
                        help="Verlet skin / d50 for both codes (default: the config's integration.skin_ratio)")
    parser.add_argument("--prefetch", choices=("auto", "on", "off"), default="auto",
                        help="software prefetch in the pair loop: auto (from kernels.PREFETCH_MIN_PARTICLES "
                             "discs on, the engine's choice), on or off (to measure it)")
    parser.add_argument("--specialisation", action="store_true",
                        help="time scene-specialised against general kernels for frictionless, undamped and "
                             "no-energy variants of the contact law (features.py)")
    parser.add_argument("--no-energy", action="store_true",
                        help="run without the energy counters (the pipeline keeps them; LAMMPS keeps none, so this "
                             "is the like-for-like step)")
    parser.add_argument("--scaling", action="store_true",
                        help="ns per particle-step at every size of --sizes, in one process, the sizes taking turns "
                             "(--repeats rounds of --steps steps each; scaling.py)")
    parser.add_argument("--sizes", default=None, metavar="N,N,...",
                        help="disc counts for --scaling and --phases (default 1000,4000,16000,64000,256000)")
    parser.add_argument("--against", metavar="REV", default=None,
                        help="time this engine against the engine of git revision REV in one process, alternating, "
                             "and compare their final states (against.py)")
    parser.add_argument("--speedup", action="store_true",
                        help="time --threads T (2 or more) against one thread in one process, alternating, and "
                             "compare their final states (speedup.py)")
    parser.add_argument("--phases", action="store_true",
                        help="time each phase of the step (drift, skin measure, forces and kick: the compiled "
                             "kernels called alone, moving nothing) and the whole step at every size of --sizes, "
                             "1 thread (phases.py)")
    parser.add_argument("--numbering", action="store_true",
                        help="time the scene's discs numbered along a Morton curve, as packed, and in a random "
                             "numbering (what a placement at random gives) in one process, alternating (numbering.py)")
    parser.add_argument("--repeats", type=_at_least(1), default=3,
                        help="best of this many timed runs of --steps steps (3): ours continues the same run, "
                             "LAMMPS reruns the scene; with --vs-lammps the two alternate, so both see the same "
                             "machine load")


# ---------------------------------------------------------------------------------------------- scene
def tile_state(st: dict, nx: int, ny: int) -> dict:
    """Periodic nx x ny copies of a rectangular-cell state (positions, radii, velocities, spins, contacts
    with their springs). Tile t = a + nx b holds discs t N .. t N + N - 1 shifted by (a Lx, b Ly)."""
    H = np.asarray(st["cell"], float)
    if H[0, 1] != 0.0 or H[1, 0] != 0.0:
        raise ValueError("only rectangular cells can be tiled")
    n = len(st["radii"])
    lx, ly = H[0, 0], H[1, 1]
    tiles = [(a, b) for b in range(ny) for a in range(nx)]
    x = np.asarray(st["positions"], float)
    pos = np.concatenate([x + [a * lx, b * ly] for a, b in tiles])
    ci, cj = np.asarray(st["contact_i"]), np.asarray(st["contact_j"])
    S = np.asarray(st["contact_shift"]).reshape(-1, 2)
    ti, tj, tS = [], [], []
    for t, (a, b) in enumerate(tiles):
        # j sits S cells away: in tile (a + S0, b + S1), wrapped into the big cell with shift floor(.)
        ta, tb = a + S[:, 0], b + S[:, 1]
        ti.append(ci + t * n)
        tj.append(cj + ((ta % nx) + nx * (tb % ny)) * n)
        tS.append(np.column_stack([ta // nx, tb // ny]))
    return dict(positions=pos, radii=np.tile(st["radii"], nx * ny), cell=np.diag([nx * lx, ny * ly]),
                velocities=np.tile(np.asarray(st["velocities"]), (nx * ny, 1)),
                spins=np.tile(np.asarray(st["spins"]), nx * ny),
                contacts=dict(i=np.concatenate(ti), j=np.concatenate(tj), shift=np.concatenate(tS),
                              spring=_tile_rows(st["contact_spring"], nx * ny)))


def _tile_rows(a, reps: int) -> np.ndarray:
    """reps copies of a along its first axis (springs: (K,) scalars or, in older packings, (K, 2) vectors)."""
    a = np.asarray(a)
    return np.tile(a, (reps,) + (1,) * (a.ndim - 1))


def permute_scene(sc: dict, order: np.ndarray) -> dict:
    """Renumber the discs: new disc k is old disc order[k] (contacts, if given, follow)."""
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    c = sc["contacts"]
    return dict(sc, positions=sc["positions"][order], radii=sc["radii"][order], velocities=sc["velocities"][order],
                spins=sc["spins"][order], contacts=None if c is None else dict(c, i=inv[c["i"]], j=inv[c["j"]]))


def _state_from_dataset(path):
    import xarray as xr
    with xr.open_dataset(path) as ds:
        keys = json.loads(ds.attrs["state_keys"])
        return {k: np.asarray(ds[k].values) for k in keys if k in ds}


def _cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dem-bench"


#: what the bench cache keeps: the KEEP_PACKINGS most recently used packings of each config name and size (a
#: packing's name carries the hash of the config and of the stages' code, so an edit leaves the old one unread),
#: and the KEEP_ENGINES most recently used other revisions' engines (--against; ~10 MB each, compiled)
KEEP_PACKINGS = 2
KEEP_ENGINES = 4
_CACHED_PACKING = re.compile(r"(?P<name>.+)_consolidation_(?P<n>\d+)_[0-9a-f]{10}\.nc")
_ENGINE_COMMIT = re.compile(r"[0-9a-f]{40}|[0-9a-f]{64}")  # SHA-1 or SHA-256 object names


def mark_used(path: Path) -> None:
    """Set path's time stamp to now: prune_bench_cache keeps the most recently used."""
    try:
        os.utime(path)
    except OSError:  # gone meanwhile (another process's prune): nothing to keep
        pass


def prune_bench_cache(root: Path | None = None, numba_root: str | None = None) -> list[Path]:
    """Delete what the bench cache (root: _cache_dir()) holds beyond KEEP_PACKINGS and KEEP_ENGINES, the least
    recently used first (mark_used), with the deleted engines' compiled code under numba_root ($NUMBA_CACHE_DIR if
    not given: an engine copy files it there, as dem_at_<commit[:12]>-<hash>/). Returns the paths deleted."""
    root = _cache_dir() if root is None else Path(root)
    numba_root = os.environ.get("NUMBA_CACHE_DIR") if numba_root is None else numba_root
    gone = []
    groups: dict[tuple, list[Path]] = {}
    for f in (root.glob("*_consolidation_*.nc") if root.is_dir() else ()):
        m = _CACHED_PACKING.fullmatch(f.name)
        if m:
            groups.setdefault((m["name"], m["n"]), []).append(f)
    for files in groups.values():
        gone += sorted(files, key=_stamp, reverse=True)[KEEP_PACKINGS:]
    engines = root / "engines"
    old = sorted((d for d in (engines.iterdir() if engines.is_dir() else ()) if _ENGINE_COMMIT.fullmatch(d.name)),
                 key=_stamp, reverse=True)[KEEP_ENGINES:]
    gone += old
    if numba_root and Path(numba_root).is_dir():
        # this engine's naming (dem_at_<commit[:12]>-<hash>), and numba's own path-based one for a copy made before it
        gone += [d for sha in old for d in Path(numba_root).glob(f"dem_at_{sha.name[:12]}[-_]*")]
    for p in gone:
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    return gone


def _stamp(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0


def _packing_fingerprint(cfg) -> str:
    """10 hex digits naming a cached packing: the config and the code of the stages that make it (so an engine
    or stage change, or another config of the same name, builds a new one instead of reading a stale one)."""
    from pipeline.graph import code_hashes
    from stages import STAGES
    code = {s.name: code_hashes(s) for s in STAGES if s.name in ("packing", "consolidation")}
    blob = json.dumps({"config": cfg.model_dump(mode="json"), "code": code}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:10]


def _consolidated_state(cfg, n: int, packing: str | None, log):
    """(state dict, how) of a consolidated packing whose size divides n as N0 k^2 (see module docstring)."""
    path = Path(packing) if packing else ROOT / "results" / cfg.name / "consolidation.nc"
    cached = _cache_dir() / f"{cfg.name}_consolidation_{n}_{_packing_fingerprint(cfg)}.nc"
    for src in (path, cached):  # a cached packing about to be read (--packing may name one too): the prune keeps it
        if src.exists() and src.resolve().parent == _cache_dir().resolve():
            mark_used(src)
    prune_bench_cache()
    for src in (path, cached):
        if src.exists():
            st = _state_from_dataset(src)
            base_n = len(st["radii"])
            k = int(round(math.sqrt(n / base_n)))
            if k >= 1 and k * k * base_n == n:
                name = str(src.relative_to(ROOT)) if src.is_relative_to(ROOT) else str(src)
                return st, (f"consolidated packing {name}" if k == 1 else
                            f"{base_n}-disc consolidated packing {name} tiled {k}x{k}")
    log(f"building a consolidated packing of {n} discs with the packing and consolidation stages "
        f"(cached in {cached}) ...")
    from stages import consolidation, packing as packing_stage
    from stages.common import state_dataset  # noqa: F401  (the stage output already is a state dataset)
    cfg_n = cfg.model_copy(update={"scene": cfg.scene.model_copy(update={"particles": n})})
    p = packing_stage.compute(cfg_n, {})
    c = consolidation.compute(cfg_n, {"packing": p.dataset})
    cached.parent.mkdir(parents=True, exist_ok=True)
    c.dataset.to_netcdf(cached)
    return _state_from_dataset(cached), f"packed and consolidated at N = {n} by the stages"


def build_scene(cfg, n: int, packing: str | None = None, sort: bool = True, log=lambda m: None) -> tuple[dict, str]:
    """Scene dict (positions, radii, cell, velocities, spins, contacts) of n consolidated discs, and how it was made."""
    st, how = _consolidated_state(cfg, n, packing, log)
    k = int(round(math.sqrt(n / len(st["radii"]))))
    sc = tile_state(st, k, k)
    if sort:
        from pipeline.dem.space import spatial_order
        sc = permute_scene(sc, spatial_order(sc["positions"], sc["cell"]))
        how += ", renumbered along a Morton curve"
    return sc, how


# ---------------------------------------------------------------------------------------------- run
def engine_bytes(sim) -> int:
    arrays = [v for v in vars(sim).values() if isinstance(v, np.ndarray)]
    arrays += [v for v in vars(sim._nl).values() if isinstance(v, np.ndarray)]
    return int(sum(a.nbytes for a in arrays))


def loading_control(cfg):
    """The biaxial stage's cell control: axis 2 at the paper's strain rate, sigma11 servo-held."""
    from pipeline.dem import CellControl
    from stages.biaxial import loading_schedule
    rate = loading_schedule(cfg)["rate"]
    return CellControl(mode=("stress", "strain"), strain_rate=(0.0, rate),
                       target_stress=(cfg.consolidation.confining_stress, 0.0), servo_gain=cfg.biaxial.servo_gain,
                       max_strain_rate=cfg.biaxial.max_strain_rate_factor * rate)


def bench_config(args):
    """The config of --config, with --skin (if given) as its integration.skin_ratio, validated as the config's
    own field is (ConfigError naming --skin)."""
    from pydantic import ValidationError

    from pipeline.config import ConfigError, load_config
    cfg = load_config(args.config)
    if getattr(args, "skin", None) is None:
        return cfg
    try:
        integ = type(cfg.integration).model_validate({**cfg.integration.model_dump(), "skin_ratio": args.skin})
    except ValidationError as exc:
        raise ConfigError(f"--skin {args.skin}: {exc.errors()[0]['msg']} (a Verlet skin in units of d50, "
                         f"e.g. 0.07)") from None
    return cfg.model_copy(update={"integration": integ})


def bench_simulation(engine, cfg, sc, args):
    """A Simulation of class ``engine`` (this engine's, or another revision's: against.py) on the bench scene
    ``sc`` with the biaxial stage's law and the options --threads, --no-energy and --prefetch."""
    from stages.common import contact_law, simulation_kwargs
    law = contact_law(cfg, local_damping=cfg.biaxial.local_damping)
    sim = engine(sc["positions"], sc["radii"], sc["cell"], law=law, velocities=sc["velocities"],
                 spins=sc["spins"], contacts=sc["contacts"],
                 **{**simulation_kwargs(cfg), "track_energy": not args.no_energy})
    sim.threads = int(args.threads)
    choose_prefetch(sim, args.prefetch)
    return sim


def choose_prefetch(sim, choice: str) -> None:
    """--prefetch: 'auto' leaves the engine's size rule (kernels.PREFETCH_MIN_PARTICLES); 'on' / 'off' pin the
    scene's build with the prefetch set so."""
    if choice != "auto":
        sim.specialise = dataclasses.replace(sim.features(), prefetch=choice == "on")


def bench(args, log=lambda m: None) -> dict:
    import numba

    from pipeline.dem import Simulation
    from stages.biaxial import loading_schedule

    cfg = bench_config(args)
    numba.set_num_threads(int(args.threads))
    sc, how = build_scene(cfg, int(args.particles), args.packing, sort=not args.no_sort, log=log)
    sim = bench_simulation(Simulation, cfg, sc, args)
    sched = loading_schedule(cfg)
    control = loading_control(cfg)
    t0 = time.perf_counter()
    if args.warmup > 0:
        sim.run(args.warmup, control, record_every=args.warmup)
    t_warm = time.perf_counter() - t0
    rb0 = sim.neighbour_rebuilds
    dm0 = sim.displacement_measures
    sm0 = sim.split_moves
    repeats = int(args.repeats)
    ours, theirs = [], []
    lm = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.run(args.steps, control, record_every=args.steps)
        ours.append((time.perf_counter() - t0) / args.steps)
        if args.vs_lammps:
            lm = _lammps(cfg, sc, sched, args)
            theirs.append(float(lm["lammps_ms_per_step"]))
    el = min(ours) * args.steps  # best run: the least disturbed by other work on the machine
    n = sim.n_particles
    res = dict(particles=n, steps=int(args.steps), threads=int(sim.threads), build=sim.features().tag,
               track_energy=sim.track_energy, repeats=repeats, ms_per_step=el / args.steps * 1e3,
               particle_steps_per_s=n * args.steps / el, ms_per_step_runs=[x * 1e3 for x in ours],
               ns_per_pair=el / args.steps / max(1, sim.listed_pairs) * 1e9, pairs=sim.listed_pairs,
               contacts=int(sim.measure()["n_contacts"]), neighbour_rebuilds=sim.neighbour_rebuilds - rb0,
               displacement_measures=sim.displacement_measures - dm0, split_moves=sim.split_moves - sm0,
               warmup_steps=int(args.warmup), warmup_s=t_warm, engine_bytes=engine_bytes(sim),
               peak_rss_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
               axial_strain_rate_per_s=sched["rate"], scene=how)
    if args.vs_lammps:
        res["lammps_ms_per_step"] = min(theirs)
        res["lammps_ms_per_step_runs"] = theirs
        res["lammps_neighbour_builds"] = lm.get("lammps_neighbour_builds")
        res["lammps_version"] = lm.get("lammps_version")
        res["ratio"] = res["ms_per_step"] / res["lammps_ms_per_step"]
        # the ratio of medians: how far the best-of ratio can be trusted on a busy machine
        res["ratio_median"] = float(np.median(ours) * 1e3 / np.median(theirs))
    return res


def _lammps(cfg, sc, sched, args) -> dict:
    """One LAMMPS run of the bench scene (lammps.run_lammps: same discs, law, dt, skin and loading)."""
    from pipeline.bench.lammps import run_lammps
    c = cfg.contact
    return run_lammps(sc["positions"], sc["radii"], sc["cell"], density=cfg.scene.density,
                      thickness=cfg.scene.thickness, kn=c.kn, kt=c.kn * c.kt_over_kn, friction=c.friction,
                      normal_damping=c.normal_damping, dt=cfg.integration.dt, axial_strain_rate=sched["rate"],
                      steps=int(args.steps), warmup=int(args.warmup), threads=1,
                      skin=cfg.integration.skin_ratio * cfg.scene.d50)


def main(args) -> int:
    log = (lambda m: print(m, file=sys.stderr, flush=True))
    if args.specialisation and args.prefetch != "auto":
        print("bench: --prefetch cannot be combined with --specialisation (that table compares builds without "
              "prefetch); drop one of them", file=sys.stderr)
        return 2
    import numba
    if args.threads > numba.config.NUMBA_NUM_THREADS:
        print(f"bench: --threads {args.threads} is more than this machine's {numba.config.NUMBA_NUM_THREADS} "
              "(numba's NUMBA_NUM_THREADS)", file=sys.stderr)
        return 2
    modes = [m for m, on in (("--scaling", args.scaling), ("--specialisation", args.specialisation),
                             ("--against", bool(args.against)), ("--speedup", args.speedup),
                             ("--numbering", args.numbering), ("--phases", args.phases)) if on]
    if len(modes) > 1:
        print(f"bench: {' and '.join(modes)} are separate measurements; run them one at a time", file=sys.stderr)
        return 2
    for mode, on in (("--against", bool(args.against)), ("--speedup", args.speedup), ("--numbering", args.numbering),
                     ("--phases", args.phases)):
        if on and args.vs_lammps:
            print(f"bench: {mode} cannot be combined with --vs-lammps; run them separately", file=sys.stderr)
            return 2
    if args.numbering and args.no_sort:
        print("bench: --numbering sets the numbering itself (Morton, as packed, random): drop --no-sort",
              file=sys.stderr)
        return 2
    if args.sizes is not None and not (args.scaling or args.phases):
        print("bench: --sizes is for --scaling and --phases (a single run takes --particles)", file=sys.stderr)
        return 2
    if args.phases and args.threads != 1:
        print("bench: --phases times the serial build (one thread): drop --threads", file=sys.stderr)
        return 2
    if args.scaling or args.phases:
        from pipeline.bench.scaling import DEFAULT_SIZES, parse_sizes
        if args.sizes is None:
            args.sizes = DEFAULT_SIZES
        try:
            parse_sizes(args.sizes)
        except ValueError as exc:
            print(f"bench: {exc}", file=sys.stderr)
            return 2
    if not Path(args.config).is_file():
        print(f"bench: no config file {args.config} (--config)", file=sys.stderr)
        return 2
    if args.scaling:
        from pipeline.bench.scaling import bench_scaling as measure, print_scaling as report
    elif args.phases:
        from pipeline.bench.phases import bench_phases as measure, print_phases as report
    elif args.specialisation:
        from pipeline.bench.features import bench_features as measure, print_table as report
    elif args.against:
        from pipeline.bench.against import bench_against as measure, print_against as report
    elif args.speedup:
        from pipeline.bench.speedup import bench_speedup as measure, print_speedup as report
    elif args.numbering:
        from pipeline.bench.numbering import bench_numbering as measure, print_numbering as report
    else:
        measure, report = bench, _print_result
    from pipeline.config import ConfigError
    try:
        res = measure(args, log=log)
    except ConfigError as exc:  # the config, or an option that overrides it (--skin): bad input
        print(f"bench: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, FileNotFoundError, ValueError) as exc:
        print(f"bench: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(res))
    else:
        report(res)
    return 0


def _print_result(res: dict) -> None:
    print(f"scene: {res['particles']} discs ({res['scene']}), {res['pairs']} listed pairs, "
          f"{res['contacts']} contacts; axial rate {res['axial_strain_rate_per_s']:.3g} /s")
    print(f"ours:   {res['ms_per_step']:.4f} ms/step (best of {res['repeats']}: "
          f"{', '.join(f'{x:.4f}' for x in res['ms_per_step_runs'])})")
    print(f"        {res['particle_steps_per_s']:.3g} particle-steps/s  "
          f"({res['ns_per_pair']:.1f} ns per listed pair)  threads {res['threads']}  "
          f"steps {res['steps']} (+{res['warmup_steps']} warm-up)  build {res['build']}"
          + ("" if res["track_energy"] else "  (no energy counters)"))
    print(f"        neighbour rebuilds {res['neighbour_rebuilds']} (skin tests measured on "
          f"{res['displacement_measures']} of {res['repeats'] * res['steps']} steps)  "
          + (f"thread split moved {res['split_moves']} times  " if "P1" in res["build"] else "")
          + f"peak RSS {res['peak_rss_bytes'] / 2**20:.0f} MiB  engine arrays {res['engine_bytes'] / 2**20:.1f} MiB")
    if "lammps_ms_per_step" in res:
        print(f"LAMMPS: {res['lammps_ms_per_step']:.4f} ms/step (best of "
              f"{', '.join(f'{x:.4f}' for x in res['lammps_ms_per_step_runs'])}; 1 process, {res['lammps_version']}), "
              f"neighbour builds {res['lammps_neighbour_builds']}")
        print(f"ratio ours/LAMMPS: {res['ratio']:.3f} (best of {res['repeats']} runs each; "
              f"ratio of the medians {res['ratio_median']:.3f})")
