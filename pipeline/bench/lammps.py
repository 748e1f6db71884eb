"""LAMMPS peer benchmark: run our biaxial scene in LAMMPS and time it.

The scene (N discs, radii, periodic rectangular cell, positions) is written as a LAMMPS data
file and run with the fixed input ``in.biaxial.lammps`` (next to this module; every mapping of
our parameters to LAMMPS's is documented there). ``run_lammps`` returns ms/step of the timed
run parsed from LAMMPS's own "Loop time" line, plus checks (disc mass, stresses).

Parameter mapping (SI throughout, ``units si``):
  mass      m = rho pi r^2 t. LAMMPS's data-file density is 3D (m = dens 4/3 pi r^3) even in 2D,
            so the data file carries the 3D-equivalent dens_i = 3 rho t / (4 r_i).
  inertia   m r^2 / 2 via ``fix nve/sphere disc``.
  kn, kt    ``pair_style gran/hooke/history Kn Kt`` (N/m), unchanged.
  damping   ours: c = 2 beta_n sqrt(m_eff kn) per pair; LAMMPS: c = m_eff gamma_n with one
            gamma_n, so gamma_n = 2 beta_n sqrt(kn / m_eff_median), m_eff_median = the median
            effective mass over the contacts of the input packing (:func:`gamma_n_for`).
  friction  xmu = mu; gamma_t = 0 (no tangential dashpot); ``limit_damping`` (F_n >= 0).
  loading   ``fix deform 1 y erate -eps_rate remap x`` (engineering rate, width fixed).
  skin      the bench passes the config's (integration.skin_ratio d50, as the engine's); with
            ``skin=None`` the config field's default ratio times d50, the median diameter of the input.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

INPUT_TEMPLATE = Path(__file__).with_name("in.biaxial.lammps")
LAMMPS_BINARIES = ("lmp", "lmp_serial", "lmp_stable", "lmp_mpi", "lmp_omp")


def lammps_available() -> str | None:
    """Path of the first LAMMPS binary on PATH (``$LAMMPS_BINARY`` first if set), else None."""
    env = os.environ.get("LAMMPS_BINARY")
    for name in ((env,) if env else ()) + LAMMPS_BINARIES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _rect_cell(cell) -> tuple[float, float]:
    H = np.asarray(cell, dtype=np.float64)
    if H.shape != (2, 2):
        raise ValueError(f"cell must be a 2x2 matrix, got shape {H.shape}")
    if H[0, 1] != 0.0 or H[1, 0] != 0.0:
        raise ValueError("only rectangular cells (diagonal H) are supported by the LAMMPS bench")
    lx, ly = float(H[0, 0]), float(H[1, 1])
    if not (lx > 0 and ly > 0):
        raise ValueError("cell lengths must be positive")
    return lx, ly


def disc_masses(radii, density: float, thickness: float) -> np.ndarray:
    """m_i = rho pi r_i^2 t (kg)."""
    r = np.asarray(radii, dtype=np.float64)
    return density * np.pi * r * r * thickness


def write_lammps_data(path, positions, radii, cell, density: float, thickness: float) -> Path:
    """Write an atom_style sphere data file (``id type diameter density x y z``) for a 2D run.

    ``positions`` (N, 2) Cartesian m (wrapped into [0, Lx) x [0, Ly)), ``radii`` (N,) m,
    ``cell`` diag(Lx, Ly) m, ``density`` rho in kg/m^3, ``thickness`` t in m. The density column
    holds the 3D-equivalent 3 rho t / (4 r) so that LAMMPS's mass = dens * 4/3 pi r^3 equals
    rho pi r^2 t (see the module docstring). The z box is [-t/2, t/2], all z = 0.
    """
    pos = np.asarray(positions, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or r.shape != (pos.shape[0],):
        raise ValueError("positions must be (N, 2) and radii (N,)")
    if np.any(r <= 0) or not np.all(np.isfinite(pos)):
        raise ValueError("radii must be positive and positions finite")
    lx, ly = _rect_cell(cell)
    x = np.mod(pos[:, 0], lx)
    y = np.mod(pos[:, 1], ly)
    x[x >= lx] = 0.0  # np.mod can round up to exactly L
    y[y >= ly] = 0.0
    dens3 = 3.0 * density * thickness / (4.0 * r)
    n = pos.shape[0]
    path = Path(path)
    with open(path, "w") as f:
        f.write(f"2D discs for the LAMMPS peer bench: rho={density!r} kg/m^3, t={thickness!r} m; "
                f"density column = 3 rho t/(4 r) (3D-equivalent, mass = rho pi r^2 t)\n\n")
        f.write(f"{n} atoms\n1 atom types\n\n")
        f.write(f"0.0 {lx!r} xlo xhi\n0.0 {ly!r} ylo yhi\n{-0.5 * thickness!r} {0.5 * thickness!r} zlo zhi\n\n")
        f.write("Atoms # sphere\n\n")
        ids = np.arange(1, n + 1)
        rows = np.column_stack([2.0 * r, dens3, x, y])
        lines = [f"{i} 1 {d!r} {rho!r} {xi!r} {yi!r} 0.0\n" for i, (d, rho, xi, yi) in
                 zip(ids, rows.tolist())]
        f.writelines(lines)
    return path


def _contact_meff(positions, radii, cell, density, thickness):
    """Effective masses of the touching pairs of the packing (may be empty)."""
    from scipy.spatial import cKDTree
    lx, ly = _rect_cell(cell)
    L = np.array([lx, ly])
    p = np.mod(np.asarray(positions, dtype=np.float64), L)
    p[p >= L] = 0.0
    r = np.asarray(radii, dtype=np.float64)
    tree = cKDTree(p, boxsize=L)
    pairs = tree.query_pairs(2.0 * r.max(), output_type="ndarray")
    if len(pairs) == 0:
        return np.empty(0)
    i, j = pairs[:, 0], pairs[:, 1]
    d = p[j] - p[i]
    d -= np.round(d / L) * L
    touching = np.hypot(d[:, 0], d[:, 1]) < r[i] + r[j]
    m = disc_masses(r, density, thickness)
    mi, mj = m[i[touching]], m[j[touching]]
    return mi * mj / (mi + mj)


def gamma_n_for(positions, radii, cell, *, density, thickness, kn, normal_damping):
    """LAMMPS gamma_n (1/s) matching damping ratio beta_n for the median contact pair.

    Returns (gamma_n, m_eff_ref, how, beta_range) where m_eff_ref is the median effective mass
    over the touching pairs (``how = "median contact pair"``), or m/2 for two discs of the median
    radius when nothing touches (``how = "two median discs"``); beta_range is the (min, max)
    damping ratio LAMMPS then gives over the touching pairs.
    """
    meff = _contact_meff(positions, radii, cell, density, thickness)
    if meff.size:
        mref, how = float(np.median(meff)), "median contact pair"
    else:
        mref, how = float(disc_masses([np.median(radii)], density, thickness)[0] / 2.0), "two median discs"
    gamma = 2.0 * normal_damping * np.sqrt(kn / mref)
    if meff.size:
        b = 0.5 * gamma * np.sqrt(meff / kn)
        brange = (float(b.min()), float(b.max()))
    else:
        brange = (normal_damping, normal_damping)
    return float(gamma), mref, how, brange


_LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
_NBUILD = re.compile(r"Neighbor list builds\s*=\s*(\d+)")
_DANGER = re.compile(r"Dangerous builds\s*=\s*(\d+)")
_BENCH = re.compile(r"^BENCH (\w+) (\S+)\s*$", re.M)
_VERSION = re.compile(r"^LAMMPS \((.+?)\)", re.M)
_TASK = re.compile(r"^(Pair|Neigh|Comm|Output|Modify|Other)\s*\|.*?\|\s*([0-9.]+)\s*$", re.M)


def _lammps_packages(binary: str) -> str:
    try:
        out = subprocess.run([binary, "-h"], capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.TimeoutExpired):
        return ""
    m = re.search(r"Installed packages:\s*\n(.*?)\n\s*\n", out, re.S)
    return m.group(1) if m else ""


def parse_log(text: str) -> dict:
    """Pull timings and BENCH values out of LAMMPS screen/log text (the last run counts)."""
    loops = list(_LOOP.finditer(text))
    if not loops:
        raise ValueError("no 'Loop time' line in LAMMPS output")
    last = loops[-1]
    tail = text[last.end():]
    loop_s, procs, steps, atoms = float(last.group(1)), int(last.group(2)), int(last.group(3)), int(last.group(4))
    out = {
        "lammps_loop_s": loop_s,
        "lammps_procs": procs,
        "lammps_steps": steps,
        "lammps_particles": atoms,
        "lammps_ms_per_step": 1e3 * loop_s / steps if steps else float("nan"),
    }
    m = _NBUILD.search(tail)
    out["lammps_neighbour_builds"] = int(m.group(1)) if m else None
    m = _DANGER.search(tail)
    out["lammps_dangerous_builds"] = int(m.group(1)) if m else None
    m = _VERSION.search(text)
    out["lammps_version"] = m.group(1) if m else None
    # timing breakdown table of the timed run: %total per section
    out["lammps_timer_percent"] = {k: float(v) for k, v in _TASK.findall(tail)}
    for k, v in _BENCH.findall(text):
        out[f"lammps_{k}"] = float(v)
    rows = _thermo_rows(text)
    out["lammps_thermo_initial"] = rows[0] if rows else None
    out["lammps_thermo_final"] = rows[-1] if rows else None
    return out


def _thermo_rows(text: str) -> list[dict]:
    """All thermo rows (dicts keyed by the header's column names), in order."""
    rows, header = [], None
    for line in text.splitlines():
        words = line.split()
        if words and words[0] == "Step":
            header = words
            continue
        if header is not None:
            try:
                vals = [float(w) for w in words]
            except ValueError:
                vals = None
            if vals and len(vals) == len(header):
                rows.append(dict(zip(header, vals)))
            else:
                header = None
    return rows


def run_lammps(positions, radii, cell, *, density, thickness, kn, kt, friction, normal_damping, dt,
               axial_strain_rate, steps, warmup=200, threads=1, workdir=None, skin=None,
               binary=None, timeout=None) -> dict:
    """Run the scene in LAMMPS (one process, no mpirun) and return timings and checks.

    ``axial_strain_rate`` > 0 compresses: the cell height shrinks as Ly0 (1 - rate t); width fixed.
    ``normal_damping`` is our beta_n (fraction of critical); see :func:`gamma_n_for`.
    ``skin`` defaults to the default of IntegrationConfig.skin_ratio x the median diameter.
    ``threads`` sets OMP_NUM_THREADS and, if the binary has the OPENMP package, ``-sf omp -pk omp
    threads``; otherwise LAMMPS runs single-threaded and ``lammps_threads`` says 1. ``workdir`` keeps the data/input/log files (default:
    a temporary folder that is removed).

    Returns a dict with at least lammps_ms_per_step, lammps_steps, lammps_particles,
    lammps_neighbour_builds, lammps_version, plus lammps_mass1 / lammps_mass1_expected,
    lammps_mass_total / lammps_mass_total_expected (kg), lammps_sigma_xx / _yy / _yy_atom (Pa,
    compression positive, contact part), lammps_gamma_n and friends. RuntimeError on failure.
    """
    binary = binary or lammps_available()
    if binary is None:
        raise RuntimeError("LAMMPS not found: no lmp binary on PATH (apt-get install lammps)")
    pos = np.asarray(positions, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64)
    n = pos.shape[0]
    if steps < 1 or warmup < 0:
        raise ValueError("steps must be >= 1 and warmup >= 0")
    if not (dt > 0 and kn > 0 and kt >= 0 and density > 0 and thickness > 0):
        raise ValueError("dt, kn, density and thickness must be positive, kt >= 0")
    if skin is None:
        from pipeline.config import IntegrationConfig
        skin = IntegrationConfig().skin_ratio * 2.0 * float(np.median(r))
    gamma_n, meff_ref, how, brange = gamma_n_for(pos, r, cell, density=density, thickness=thickness,
                                                 kn=kn, normal_damping=normal_damping)
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="lammps_bench_")
        wd = Path(tmp.name)
    else:
        wd = Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
    try:
        write_lammps_data(wd / "scene.data", pos, r, cell, density, thickness)
        shutil.copyfile(INPUT_TEMPLATE, wd / "in.biaxial.lammps")
        var = {
            "datafile": "scene.data", "kn": kn, "kt": kt, "gamman": gamma_n, "mu": friction, "dt": dt,
            "erate": -float(axial_strain_rate), "skin": skin, "thickness": thickness,
            "warmup": int(warmup), "steps": int(steps), "ntotal": int(warmup) + int(steps),
        }
        cmd = [binary, "-in", "in.biaxial.lammps", "-log", "log.lammps", "-nocite", "-echo", "none"]
        for k, v in var.items():
            cmd += ["-var", k, v if isinstance(v, str) else repr(float(v)) if isinstance(v, float) else str(v)]
        threads_eff = 1
        if threads > 1 and "OPENMP" in _lammps_packages(binary).split():
            cmd += ["-sf", "omp", "-pk", "omp", str(int(threads))]
            threads_eff = int(threads)
        env = dict(os.environ, OMP_NUM_THREADS=str(int(threads)))
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=wd, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as e:
            raise RuntimeError(f"LAMMPS timed out after {timeout} s") from e
        wall = time.perf_counter() - t0
        text = proc.stdout + "\n" + proc.stderr
        if proc.returncode != 0 or "ERROR" in text:
            last = "\n".join(text.strip().splitlines()[-25:])
            raise RuntimeError(f"LAMMPS failed (exit code {proc.returncode}) in {wd}; last lines:\n{last}")
        try:
            res = parse_log(proc.stdout)
        except ValueError as e:
            last = "\n".join(text.strip().splitlines()[-25:])
            raise RuntimeError(f"could not parse LAMMPS output ({e}); last lines:\n{last}") from e
    finally:
        if tmp is not None:
            tmp.cleanup()
    if res["lammps_steps"] != int(steps) or res["lammps_particles"] != n:
        raise RuntimeError(f"LAMMPS ran {res['lammps_steps']} steps on {res['lammps_particles']} atoms, "
                           f"expected {steps} on {n} (atoms lost?)")
    m = disc_masses(r, density, thickness)
    res.update({
        "lammps_binary": binary,
        "lammps_threads": threads_eff,
        "lammps_wall_s": wall,
        "lammps_mass1_expected": float(m[0]),
        "lammps_mass_total_expected": float(m.sum()),
        "lammps_gamma_n": gamma_n,
        "lammps_gamma_n_meff": meff_ref,
        "lammps_gamma_n_from": how,
        "lammps_beta_n_range": brange,
        "lammps_skin": skin,
        "lammps_workdir": None if tmp is not None else str(wd),
    })
    return res


def main(argv=None) -> int:
    """``python -m pipeline.bench.lammps --side 50 --rows 80 --steps 2000``: time a hex scene."""
    import argparse
    import json

    from pipeline.bench.scene import hex_scene
    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--side", type=int, default=50)
    p.add_argument("--rows", type=int, default=80)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--rate", type=float, default=1.0, help="axial strain rate, 1/s")
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--workdir", default=None)
    a = p.parse_args(argv)
    pos, r, H = hex_scene(a.side, n_rows=a.rows)
    kn = 2.5e8
    for _ in range(a.repeat):
        res = run_lammps(pos, r, H, density=2000.0, thickness=1.0, kn=kn, kt=0.25 * kn, friction=0.5,
                         normal_damping=0.1, dt=1e-6, axial_strain_rate=a.rate, steps=a.steps,
                         warmup=a.warmup, workdir=a.workdir)
        print(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
