"""Void cells and the slip field of a periodic 2D disc packing (Kuhn 1997/1999, Bagi 1996).

Arrays in, arrays out: this package knows nothing of files, configs or stages.

Conventions
-----------
* SI units.  The periodic cell is H (2,2) with the cell vectors as columns; a contact p-q
  has an integer image shift S with branch vector b_pq = x_q + H S - x_p.
* Particle graph (``graph``): contacts are deduplicated; crossing branch segments are
  resolved by dropping, of each crossing pair, the contact with the smaller overlap
  r_p + r_q - |b| (ties: larger canonical index), counted in
  ``invariants["crossings_resolved"]``; then rattlers (no contact) are dropped, pendants
  (degree <= 1) repeatedly, and the largest connected component is kept.
* Faces (``faces``): counter-clockwise rotation system, successor of p->q is q->r with r
  just before p in q's CCW order; faces are walked CCW (area > 0) and unwrapped by
  accumulating image shifts from their first vertex.  ``extract_void_cells`` checks
  (``strict=True``) closure, positive area, V - E + F = 0 and sum A = det H.
  ``mean_valence`` is the mean number of distinct particles per cell, and
  ``coordination_valence_residual`` = 1/<n> + 1/<l> - 1/2 with l the valence: 0 to
  round-off unless some cells meet a disc twice (``n_cut_vertex_faces``: valence < the
  cell's vertex count), then positive. (With l = ``mean_face_size`` = 2E/F the identity is
  V - E + F = 0 again.)
* Gradient (``gradient``): Lbar_f = (1/A) sum_k 1/2 (V_k + V_{k+1}) (x) J(X_{k+1} - X_k),
  J(a) = (a_2, -a_1), V_k = du_k + dH S_k: a displacement-gradient *increment*
  (Lbar[i, j] = d du_i / d x_j); divide by time or strain outside, consistently with
  Lbar_cell = dH H1^-1.
* Slip (``slip``): phi = Lbar_f : Phi(beta, +/-) / |Dbar|, Dbar = sym(Lbar_cell),
  |Dbar| Frobenius.  Phi(+) = t (x) n is simple shear on planes at +beta with
  counter-clockwise spin (sinistral): LEFT slip; Phi(-) is dextral shear on planes at
  -beta: RIGHT slip.  ``LEFT == "plus"``, ``RIGHT == "minus"``.
* Statistics: ``top_share`` = sum of A|phi| over the ceil(0.1 F) cells with the largest
  |phi|, divided by sum of A|phi| over all cells.
* Bands (``bands``): phi optionally clipped to a quantile of |phi|; power spectrum of a nearest-centroid raster
  of the periodic cell;
  angle of the angular-spectrum peak (degrees from x, in (-90, 90]); uncertainty = its
  standard error by a parametric bootstrap (+ lattice resolution); significance p against
  isotropic spectra of the same radial profile.
"""
from .bands import band_orientation, rasterize
from .faces import VoidCellError, VoidCells, extract_void_cells, walk_faces
from .gradient import cell_velocity_gradient, velocity_gradients
from .slip import (LEFT, NORMALISATION, RIGHT, SLIP_SENSE, TOP_FRACTION, slip_field,
                   slip_modes, slip_statistics)

#: One-line statements of every choice, for the artefact attributes.
CONVENTIONS = {
    "slip_left": "left slip = mode 'plus' (Phi(beta,+)): " + SLIP_SENSE["plus"],
    "slip_right": "right slip = mode 'minus' (Phi(beta,-)): " + SLIP_SENSE["minus"],
    "slip_normalisation": NORMALISATION,
    "gradient": ("Lbar_f = (1/A) sum_k 1/2 (V_k + V_{k+1}) outer J(X_{k+1} - X_k), J(a) = (a2, -a1), "
                 "V_k = du_k + dH S_k, geometry of the first snapshot, centre translations only"),
    "top_share": ("sum of A|phi| over the ceil(0.1 F) cells with the largest |phi| / "
                  "sum of A|phi| over all F cells"),
    "negative_area_fraction": "sum of A over cells with phi < 0 / sum of A",
    "band_orientation": ("phi clipped to +/- the slip.band_clip_quantile quantile of |phi|; peak of the angular "
                         "power spectrum (1 deg bins, 4 deg Gaussian smoothing) "
                         "of a nearest-centroid raster of phi on the periodic cell, wavelengths >= 3 "
                         "mean cell sizes; refined by a background-subtracted doubled-angle mean "
                         "within +/-20 deg; angle of the bands from the x axis, CCW, in (-90, 90]; "
                         "uncertainty = the angle's standard error (parametric bootstrap: mode powers "
                         "times Gamma(2, 1/2), 200 resamples) (+) half the wave-vector lattice spacing at the peak "
                         "wave number, in quadrature; significance p = the angular contrast against isotropic "
                         "spectra with the same shell-mean powers"),
    "crossings": ("of each pair of crossing branch segments the contact with the smaller overlap "
                  "r_p + r_q - |b| is dropped (ties: larger canonical index)"),
    "pruning": "rattlers, then degree <= 1 repeatedly (pendants), then the largest component",
    "valence": "number of distinct particles around a void cell",
}

#: "left"/"right" -> the tuple position in ``slip_modes()``/``slip_field()`` output
MODE_INDEX = {"plus": 0, "minus": 1}
SLIP_LABELS = {"left": LEFT, "right": RIGHT}

__all__ = [
    "extract_void_cells", "VoidCells", "VoidCellError", "walk_faces",
    "velocity_gradients", "cell_velocity_gradient",
    "slip_modes", "slip_field", "slip_statistics",
    "band_orientation", "rasterize",
    "LEFT", "RIGHT", "SLIP_SENSE", "SLIP_LABELS", "MODE_INDEX", "NORMALISATION",
    "TOP_FRACTION", "CONVENTIONS",
]
