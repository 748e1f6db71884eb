"""Stage ``voidcells``: the particle graph and its faces at each snapshot pair's first snapshot.

Layout: faces of all pairs are concatenated along ``face`` (``pair_face_offset`` gives each
pair's range) and their vertices along ``vertex`` (``face_vertex_offset``, global).
Invariants are recorded per pair and must hold to round-off (the extraction is strict).
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from pipeline.artefacts import var
from pipeline.config import PipelineConfig
from pipeline.graph import StageOutput
from pipeline.voidcells import CONVENTIONS, VoidCells, extract_void_cells

INVARIANTS = {
    "n_vertices": ("1", "discs in the pruned particle graph"),
    "n_edges": ("1", "contacts in the pruned particle graph"),
    "n_faces": ("1", "void cells"),
    "euler": ("1", "V - E + F (0 on the torus)"),
    "area_sum_rel_error": ("1", "|sum of cell areas - det H| / det H"),
    "crossings_resolved": ("1", "crossing branch pairs resolved by dropping a contact"),
    "n_rattlers": ("1", "discs without contacts"),
    "n_pendants": ("1", "discs pruned as pendants"),
    "n_outside_largest_component": ("1", "discs pruned outside the largest connected component"),
    "n_open_faces": ("1", "faces whose image shifts do not close (0: the graph spans the torus)"),
    "mean_coordination": ("1", "mean coordination <n> of the pruned graph"),
    "mean_valence": ("1", "mean valence <l> (distinct discs per cell)"),
    "n_cut_vertex_faces": ("1", "cells that meet a disc twice (valence < vertex count)"),
    "coordination_valence_residual": ("1", "1/<n> + 1/<l> - 1/2 with the valence l: 0 without cut-vertex cells"),
    "closure_max": ("m", "largest |sum of branch vectors| around a cell"),
    "min_area": ("m2", "smallest cell area"),
}


def snapshot_geometry(biaxial: xr.Dataset, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Wrapped Cartesian positions (N,2) and cell (2,2) of snapshot k."""
    cell = biaxial.snapshot_cell.values[k]
    reduced = biaxial.snapshot_reduced.values[k]
    return reduced @ cell.T, cell  # the engine keeps reduced coordinates in [0, 1): no re-wrapping


def pair_cells(cfg: PipelineConfig, biaxial: xr.Dataset, pair: int) -> VoidCells:
    k = int(biaxial.pair_first.values[pair])
    lo, hi = biaxial.pair_contact_offset.values[pair: pair + 2]
    pos, cell = snapshot_geometry(biaxial, k)
    keep = np.arange(lo, hi)
    if cfg.voidcells.min_overlap > 0:
        ci, cj = biaxial.contact_i.values[keep], biaxial.contact_j.values[keep]
        r = biaxial.radius.values
        s = biaxial.contact_shift.values[keep]
        branch = pos[cj] + s @ cell.T - pos[ci]
        overlap = r[ci] + r[cj] - np.hypot(branch[:, 0], branch[:, 1])
        keep = keep[overlap > cfg.voidcells.min_overlap * 2 * np.median(r)]
    return extract_void_cells(pos, biaxial.radius.values, cell, biaxial.contact_i.values[keep],
                              biaxial.contact_j.values[keep], biaxial.contact_shift.values[keep])


def compute(cfg: PipelineConfig, inputs: dict) -> StageOutput:
    b = inputs["biaxial"]
    n_pairs = b.sizes["pair"]
    cells = [pair_cells(cfg, b, p) for p in range(n_pairs)]
    face_counts = [c.n_faces for c in cells]
    vertex_base = np.concatenate([[0], np.cumsum([len(c.vertices) for c in cells])])
    face_vertex_offset = np.concatenate(
        [[0]] + [c.offsets[1:] + vertex_base[i] for i, c in enumerate(cells)]).astype(np.int64)
    v = {
        "pair_first": var(("pair",), b.pair_first.values, "1", "biaxial snapshot index of the pair's first snapshot"),
        "pair_axial_strain": var(("pair",), b.snapshot_axial_strain.values[b.pair_first.values], "1",
                                 "eps22 of the pair's first snapshot"),
        "pair_face_offset": var(("pair_edge",), np.concatenate([[0], np.cumsum(face_counts)]).astype(np.int64), "1",
                                "CSR offsets of each pair's faces"),
        "face_vertex_offset": var(("face_edge",), face_vertex_offset, "1", "CSR offsets of each face's vertices"),
        "vertex_particle": var(("vertex",), np.concatenate([c.vertices for c in cells]), "1",
                               "disc at the vertex, counter-clockwise around its cell"),
        "vertex_shift": var(("vertex", "axis"), np.concatenate([c.vertex_shifts for c in cells]), "1",
                            "image shift accumulated from the cell's first vertex"),
        "face_area": var(("face",), np.concatenate([c.area for c in cells]), "m2", "void cell area"),
        "face_centroid": var(("face", "axis"), np.concatenate([c.centroid for c in cells]), "m",
                             "void cell centroid, wrapped into the cell"),
        "face_valence": var(("face",), np.concatenate([c.valence for c in cells]), "1",
                            "valence: distinct discs around the cell"),
    }
    for key, (units, long_name) in INVARIANTS.items():
        v[key] = var(("pair",), np.array([c.invariants[key] for c in cells]), units, long_name)
    ds = xr.Dataset(v)
    ds.attrs.update({"title": "void cells of the particle graph",
                     "method": "Kuhn (1997) / Bagi (1996): contacts -> crossings resolved -> rattlers and pendants "
                               "pruned -> largest component -> counter-clockwise face walk on the torus",
                     **{f"convention_{k}": CONVENTIONS[k] for k in ("crossings", "pruning", "valence")}})
    inv = {k: np.array([c.invariants[k] for c in cells]) for k in INVARIANTS}
    metrics = {
        "pairs": int(n_pairs),
        "faces_mean": float(np.mean(face_counts)),
        "euler_max_abs": int(np.max(np.abs(inv["euler"]))),
        "area_sum_rel_error_max": float(np.max(inv["area_sum_rel_error"])),
        "crossings_resolved_total": int(np.sum(inv["crossings_resolved"])),
        "mean_coordination": float(np.mean(inv["mean_coordination"])),
        "mean_valence": float(np.mean(inv["mean_valence"])),
        "cut_vertex_faces_total": int(np.sum(inv["n_cut_vertex_faces"])),
        # over the pairs without cut-vertex cells only: there the identity is exact (faces.py); None if none is
        "coordination_valence_identity_pairs": int(np.sum(inv["n_cut_vertex_faces"] == 0)),
        "coordination_valence_identity_max": (float(np.max(np.abs(inv["coordination_valence_residual"][
            inv["n_cut_vertex_faces"] == 0]))) if np.any(inv["n_cut_vertex_faces"] == 0) else None),
    }
    return StageOutput(ds, metrics)


def load_pair_cells(voidcells: xr.Dataset, biaxial: xr.Dataset, pair: int) -> VoidCells:
    """Rebuild the VoidCells of one pair from the artefacts (geometry from the biaxial snapshot)."""
    f0, f1 = voidcells.pair_face_offset.values[pair: pair + 2]
    offs = voidcells.face_vertex_offset.values[f0: f1 + 1]
    v0, v1 = offs[0], offs[-1]
    pos, cell = snapshot_geometry(biaxial, int(voidcells.pair_first.values[pair]))
    return VoidCells(offsets=offs - v0, vertices=voidcells.vertex_particle.values[v0:v1],
                     vertex_shifts=voidcells.vertex_shift.values[v0:v1], area=voidcells.face_area.values[f0:f1],
                     centroid=voidcells.face_centroid.values[f0:f1], valence=voidcells.face_valence.values[f0:f1],
                     positions=pos, cell=cell)
